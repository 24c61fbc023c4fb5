"""Paired write/load helpers for every stage artifact, so file names and layouts live in one place.

Tables are Parquet (pyarrow); fixed-width vectors are stored as fixed-size-list columns so that
one row is one frame. Masks and clouds are compact binary (`.npz` of packed bits / ragged arrays).
`schemas/artifacts.md` documents every file.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

FRAMES_TABLE = "frames.parquet"
LANDMARKS_TABLE = "landmarks.parquet"
MASKS_FILE = "masks.bin"
MASK_FRAMES_TABLE = "mask_frames.parquet"
GRIPPER_TABLE = "gripper_frames.parquet"
ACTIONS_TABLE = "actions.parquet"
CLOUDS_FILE = "clouds.npz"
CAPTURE_COPY = "capture.json"
VIEWS_FILE = "views.npz"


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


def write_clouds(path: Path, frame_index: np.ndarray, clouds: list[np.ndarray], labels: list[np.ndarray]) -> None:
    """Ragged per-frame clouds → one `.npz`: `points` (ΣN, 6) float32 xyz+rgb, `labels` (ΣN,) uint8,
    `offsets` (T+1,) int64 so that frame t is `points[offsets[t]:offsets[t+1]]`."""
    counts = np.asarray([len(c) for c in clouds], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    points = np.concatenate(clouds, axis=0).astype(np.float32) if clouds else np.zeros((0, 6), np.float32)
    label = np.concatenate(labels).astype(np.uint8) if labels else np.zeros((0,), np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, frame_index=np.asarray(frame_index, dtype=np.int64), points=points, labels=label, offsets=offsets)
    path.write_bytes(buffer.getvalue())


class CloudSequence:
    """Read-side view of a clouds file: `len()`, and `[t]` → (points (N,6), labels (N,))."""

    def __init__(self, path: Path):
        with np.load(path) as data:
            self.frame_index = data["frame_index"]
            self.points = data["points"]
            self.labels = data["labels"]
            self.offsets = data["offsets"]

    def __len__(self) -> int:
        return len(self.frame_index)

    def __getitem__(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.offsets[t], self.offsets[t + 1]
        return self.points[lo:hi], self.labels[lo:hi]
