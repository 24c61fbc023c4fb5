"""Paired write/load helpers for every stage artifact, so file names and layouts live in one place.

Tables are Parquet (pyarrow); fixed-width vectors are stored as fixed-size-list columns so that
one row is one frame. Masks are a compact binary stream of packed bits; clouds and canonical views are folders of raw
arrays written one frame at a time and read back a frame at a time, so no stage holds a whole
episode's frames at once.
`schemas/artifacts.md` documents every file.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ved_data.errors import VedError

FRAMES_TABLE = "frames.parquet"
LANDMARKS_TABLE = "landmarks.parquet"
MASKS_FILE = "masks.bin"
MASK_FRAMES_TABLE = "mask_frames.parquet"
GRIPPER_TABLE = "gripper_frames.parquet"
ACTIONS_TABLE = "actions.parquet"
CLOUDS_FILE = "clouds"  # a folder: see `CloudWriter`
CAPTURE_COPY = "capture.json"
VIEWS_FILE = "views"  # a folder: see `ViewWriter`
MASK_FRAMES_TABLE = "mask_frames.parquet"  # optional, from the masks stage: frame_index, mask_trusted


def _column(values: np.ndarray) -> pa.Array:
    """One Parquet column from a (T,) or (T, *shape) array: fixed-size lists for vectors."""
    values = np.asarray(values)
    if values.ndim == 1:
        if values.dtype.kind in "US":
            return pa.array(values.tolist(), type=pa.string())
        return pa.array(values)
    flat = values.reshape(values.shape[0], -1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), flat.shape[1])


def write_table(path: Path, columns: dict[str, np.ndarray], metadata: dict[str, str] | None = None) -> None:
    """Write equal-length per-frame arrays as one Parquet table; vector shapes go in the metadata."""
    shapes = {name: list(np.asarray(v).shape[1:]) for name, v in columns.items()}
    table = pa.table({name: _column(values) for name, values in columns.items()})
    meta = {"ved_data.shapes": json.dumps(shapes), **(metadata or {})}
    table = table.replace_schema_metadata({k.encode(): str(v).encode() for k, v in meta.items()})
    pq.write_table(table, path)


def load_table(path: Path) -> dict[str, np.ndarray]:
    """Read a table written by `write_table`, restoring each column's per-frame shape."""
    table = pq.read_table(path)
    raw_meta = table.schema.metadata or {}
    shapes: dict[str, list[int]] = json.loads(raw_meta.get(b"ved_data.shapes", b"{}").decode())
    out: dict[str, np.ndarray] = {}
    for name in table.column_names:
        column = table.column(name).combine_chunks()
        if pa.types.is_fixed_size_list(column.type):
            flat = column.flatten().to_numpy(zero_copy_only=False)
            out[name] = flat.reshape((len(column), *shapes.get(name, [column.type.list_size])))
        elif pa.types.is_string(column.type):
            out[name] = np.asarray(column.to_pylist(), dtype=object)
        else:
            out[name] = column.to_numpy(zero_copy_only=False)
    return out


def table_metadata(path: Path) -> dict[str, str]:
    raw = pq.read_schema(path).metadata or {}
    return {k.decode(): v.decode() for k, v in raw.items()}


def write_masks(path: Path, masks: np.ndarray) -> None:
    """(T, H, W) bool → the compact mask stream of `ved_data.perception.mask_codec.encode_masks`."""
    from ved_data.perception.mask_codec import encode_masks

    path.write_bytes(encode_masks(np.asarray(masks, dtype=bool)))


def load_masks(path: Path) -> np.ndarray:
    """Inverse of `write_masks`: (T, H, W) bool."""
    from ved_data.perception.mask_codec import decode_masks

    return decode_masks(path.read_bytes())


def iter_masks(path: Path) -> Iterator[np.ndarray]:
    """The frames of a mask stream (`write_masks`) one (H, W) bool at a time, decompressed as they
    are needed: a long episode's masks never sit in memory together."""
    from ved_data.perception.mask_codec import iter_decode_masks

    return iter_decode_masks(path)




class CloudWriter:
    """Per-frame clouds appended to a folder as they are made: `points.f32` (ΣN, 6) float32 xyz+rgb
    and `labels.u8` (ΣN,) uint8, raw little-endian; `index.npz` (`frame_index`, `offsets` (T+1,))
    is written by `close`, so frame t is rows offsets[t]:offsets[t+1]."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._points = open(self.folder / "points.f32", "wb")
        self._labels = open(self.folder / "labels.u8", "wb")
        self._frame_index: list[int] = []
        self._offsets = [0]

    def add(self, frame_index: int, points: np.ndarray, labels: np.ndarray) -> None:
        points = np.ascontiguousarray(points, dtype="<f4")
        labels = np.ascontiguousarray(labels, dtype=np.uint8)
        if points.ndim != 2 or points.shape[1] != 6 or len(labels) != len(points):
            raise VedError(f"frame {frame_index}: cloud must be (N, 6) with N labels, got {points.shape} and {labels.shape}")
        self._points.write(points.tobytes())
        self._labels.write(labels.tobytes())
        self._frame_index.append(int(frame_index))
        self._offsets.append(self._offsets[-1] + len(points))

    def close(self) -> None:
        self._points.close()
        self._labels.close()
        np.savez(self.folder / "index.npz", frame_index=np.asarray(self._frame_index, dtype=np.int64),
                 offsets=np.asarray(self._offsets, dtype=np.int64))

    def __enter__(self) -> "CloudWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_clouds(path: Path, frame_index: np.ndarray, clouds: list[np.ndarray], labels: list[np.ndarray]) -> None:
    """All of an episode's clouds at once (tests, tools); the canonical stage streams a `CloudWriter`."""
    with CloudWriter(path) as writer:
        for index, cloud, label in zip(frame_index, clouds, labels):
            writer.add(int(index), cloud, label)


class RawRows:
    """Rows of a raw file, `[a:b]` read on demand with plain file reads into a fresh array.

    Not a memory map: the pages of a mapped file count in the process's resident memory once read
    and stay there while it is mapped, so reading an episode's clouds through a map made the export's
    RSS grow by the size of the episode's clouds.
    """

    def __init__(self, path: Path, dtype: str, rows: int, shape: tuple[int, ...] = ()):
        self.path, self.dtype, self.rows, self.shape = Path(path), np.dtype(dtype), int(rows), tuple(shape)
        self.row_items = int(np.prod(self.shape, dtype=np.int64))

    def __len__(self) -> int:
        return self.rows

    def __getitem__(self, rows: slice) -> np.ndarray:
        start, stop, step = rows.indices(self.rows)
        if step != 1:
            raise IndexError("RawRows reads contiguous rows only")
        count = max(stop - start, 0)
        if count == 0:
            return np.zeros((0, *self.shape), dtype=self.dtype)
        data = np.fromfile(self.path, dtype=self.dtype, count=count * self.row_items,
                           offset=start * self.row_items * self.dtype.itemsize)
        return data.reshape(count, *self.shape)


class CloudSequence:
    """Read-side view of a clouds folder: `len()`, and `[t]` → (points (N,6), labels (N,)), read
    from the raw files on demand (only the frames asked for, `RawRows`)."""

    def __init__(self, path: Path):
        with np.load(Path(path) / "index.npz") as data:
            self.frame_index = data["frame_index"]
            self.offsets = data["offsets"]
        total = int(self.offsets[-1])
        self.points = RawRows(Path(path) / "points.f32", "<f4", total, (6,))
        self.labels = RawRows(Path(path) / "labels.u8", "u1", total)

    def __len__(self) -> int:
        return len(self.frame_index)

    def __getitem__(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.offsets[t], self.offsets[t + 1]
        return np.asarray(self.points[lo:hi]), np.asarray(self.labels[lo:hi])


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) metres → uint16 millimetres, rounded, clipped to the uint16 range (0 stays 0)."""
    return np.round(depth_m * MM_PER_M).clip(0, np.iinfo(np.uint16).max).astype(np.uint16)


MM_PER_M = 1000.0


def _changed_box(image: np.ndarray, base: np.ndarray) -> tuple[int, int, int, int]:
    """(top, left, bottom, right), bottom/right exclusive, of the pixels where `image` != `base`; empty box if none.

    Reduced along whole rows of the (H, W*C) layout (contiguous, fast) rather than per pixel.
    """
    height, width = image.shape[:2]
    changed = np.not_equal(image, base).reshape(height, -1)
    rows = np.flatnonzero(changed.any(axis=1))
    if len(rows) == 0:
        return 0, 0, 0, 0
    cols = np.flatnonzero(changed[rows[0]:rows[-1] + 1].any(axis=0).reshape(width, -1).any(axis=1))
    return int(rows[0]), int(cols[0]), int(rows[-1]) + 1, int(cols[-1]) + 1


class _PatchStream:
    """Raw patches of one view kind appended to one file, with their boxes and offsets."""

    def __init__(self, path: Path, dtype: str):
        self.file = open(path, "wb")
        self.dtype = dtype
        self.boxes: list[tuple[int, int, int, int]] = []
        self.offsets = [0]

    def add(self, image: np.ndarray, base: np.ndarray) -> None:
        top, left, bottom, right = _changed_box(image, base)
        patch = np.ascontiguousarray(image[top:bottom, left:right], dtype=self.dtype)
        self.file.write(patch.tobytes())
        self.boxes.append((top, left, bottom, right))
        self.offsets.append(self.offsets[-1] + patch.size)


class ViewWriter:
    """The canonical views of an episode, stored as what differs from the raw frames they came from.

    A canonical view equals its raw colour frame except where the embodiment was filled and the CER
    drawn, so each view is stored as the box around its changed pixels (`patches.u8`, raw) and
    read back as "decode the raw frame, paste the patch": writing costs next to nothing, reading
    one PNG decode, and the raw data are never modified. The depth view (only with --with-depth)
    is stored alike against the raw depth in millimetres (`depth_patches.u16`), and the CER-free view
    (only with --with-background) against the raw colour (`background_patches.u8`). `index.npz` holds
    frame_index, the raw colour and depth paths, the boxes, the offsets and the depth scale.
    """

    def __init__(self, folder: Path, depth_scale: float, with_depth: bool, with_background: bool = False):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.depth_scale = float(depth_scale)
        self.color = _PatchStream(self.folder / "patches.u8", "u1")
        self.depth = _PatchStream(self.folder / "depth_patches.u16", "<u2") if with_depth else None
        self.background = _PatchStream(self.folder / "background_patches.u8", "u1") if with_background else None
        self.frame_index: list[int] = []
        self.color_paths: list[str] = []
        self.depth_paths: list[str] = []

    def add(self, frame_index: int, color_path: Path, depth_path: Path, view: np.ndarray, raw_color: np.ndarray,
            depth_view_mm: np.ndarray | None = None, raw_depth_mm: np.ndarray | None = None,
            background_view: np.ndarray | None = None) -> None:
        self.color.add(view, raw_color)
        if self.background is not None:
            if background_view is None:
                raise VedError(f"frame {frame_index}: the CER-free view was asked for but not given")
            self.background.add(background_view, raw_color)
        if self.depth is not None:
            if depth_view_mm is None or raw_depth_mm is None:
                raise VedError(f"frame {frame_index}: the depth view was asked for but not given")
            self.depth.add(depth_view_mm, raw_depth_mm)
        self.frame_index.append(int(frame_index))
        self.color_paths.append(str(color_path))
        self.depth_paths.append(str(depth_path))

    def close(self) -> None:
        arrays: dict[str, np.ndarray] = {
            "frame_index": np.asarray(self.frame_index, dtype=np.int64),
            "color_path": np.asarray(self.color_paths, dtype=str),
            "depth_path": np.asarray(self.depth_paths, dtype=str),
            "depth_scale": np.asarray(self.depth_scale),
        }
        for name, stream in (("color", self.color), ("depth", self.depth), ("background", self.background)):
            if stream is not None:
                stream.file.close()
                arrays[f"{name}_boxes"] = np.asarray(stream.boxes, dtype=np.int32).reshape(-1, 4)
                arrays[f"{name}_offsets"] = np.asarray(stream.offsets, dtype=np.int64)
        np.savez(self.folder / "index.npz", **arrays)

    def __enter__(self) -> "ViewWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ViewSequence:
    """Read-side view of a views folder: `len()`, `[k]` → (H, W, 3) uint8 RGB canonical view of the
    k-th kept frame, `depth_mm(k)` → (H, W) uint16 canonical depth (only if it was stored)."""

    def __init__(self, path: Path):
        self.folder = Path(path)
        with np.load(self.folder / "index.npz") as data:
            index = {name: data[name] for name in data.files}
        self.frame_index = index["frame_index"]
        self.color_paths, self.depth_paths = index["color_path"], index["depth_path"]
        self.depth_scale = float(index["depth_scale"])
        self._color = (index["color_boxes"], index["color_offsets"],
                       RawRows(self.folder / "patches.u8", "u1", int(index["color_offsets"][-1])))
        self.has_depth = "depth_boxes" in index
        if self.has_depth:
            self._depth = (index["depth_boxes"], index["depth_offsets"],
                           RawRows(self.folder / "depth_patches.u16", "<u2", int(index["depth_offsets"][-1])))
        self.has_background = "background_boxes" in index
        if self.has_background:
            self._background = (index["background_boxes"], index["background_offsets"],
                                RawRows(self.folder / "background_patches.u8", "u1", int(index["background_offsets"][-1])))

    def __len__(self) -> int:
        return len(self.frame_index)

    @staticmethod
    def _paste(base: np.ndarray, stream: tuple[np.ndarray, np.ndarray, np.ndarray], k: int) -> np.ndarray:
        boxes, offsets, data = stream
        top, left, bottom, right = (int(v) for v in boxes[k])
        if bottom > top and right > left:
            patch = np.asarray(data[offsets[k]:offsets[k + 1]])
            base[top:bottom, left:right] = patch.reshape(bottom - top, right - left, *base.shape[2:])
        return base

    def __getitem__(self, k: int) -> np.ndarray:
        from ved_data.capture import read_color

        return self._paste(read_color(Path(self.color_paths[k]), int(self.frame_index[k])), self._color, k)

    def background(self, k: int) -> np.ndarray:
        """(H, W, 3) uint8 CER-free canonical view of the k-th kept frame (only if it was stored)."""
        from ved_data.capture import read_color

        if not self.has_background:
            raise VedError(f"{self.folder}: no CER-free view was stored (canonicalize with --with-background)")
        return self._paste(read_color(Path(self.color_paths[k]), int(self.frame_index[k])), self._background, k)

    def depth_mm(self, k: int) -> np.ndarray:
        from ved_data.capture import read_depth_raw

        if not self.has_depth:
            raise VedError(f"{self.folder}: no canonical depth view was stored (canonicalize with --with-depth)")
        raw = read_depth_raw(Path(self.depth_paths[k]), int(self.frame_index[k]))
        base = depth_to_mm(raw.astype(np.float32) * np.float32(self.depth_scale))
        return self._paste(base, self._depth, k)
