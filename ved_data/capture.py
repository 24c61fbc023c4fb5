"""The raw capture contract: what a recorded episode must look like, and its validation.

A raw root holds one folder per episode::

    raw/
      episode_000/
        capture.json          # CaptureMeta below (schemas/capture.schema.json)
        color/000000.png      # 8-bit RGB, .png or .jpg
        depth/000000.png      # uint16, registered to colour, `depth_scale` metres per unit
        cameras/<name>/color/000000.png   # optional extra calibrated cameras (`cameras` in capture.json)
        cameras/<name>/depth/000000.png   # frame numbers of their own; paired by timestamp at ingest

Raw data is only ever read. Validation collects what is wrong and raises one `CaptureError`
naming the file, the frame and the problem, so that the pipeline can stop that episode, go on
with the others and list the failure at the end.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import tempfile
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Iterator, Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ved_data.errors import CaptureError
from ved_data.geometry.camera import CameraIntrinsics

logger = logging.getLogger(__name__)

CAPTURE_FILE = "capture.json"
COLOR_DIR = "color"
DEPTH_DIR = "depth"
CAMERAS_DIR = "cameras"
COLOR_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".png",)
CAPTURE_SCHEMA_VERSION = 1


class Distortion(BaseModel):
    """Lens distortion of the colour camera, OpenCV's model and coefficient order."""

    model_config = ConfigDict(extra="forbid")
    model: Literal["opencv"] = "opencv"
    coeffs: list[float] = Field(min_length=4, max_length=14, description="k1, k2, p1, p2[, k3, ...]")


class CameraModel(BaseModel):
    """Pinhole intrinsics of the colour camera (depth is registered to it)."""

    model_config = ConfigDict(extra="forbid")
    width: int = Field(gt=0, description="image width in pixels")
    height: int = Field(gt=0, description="image height in pixels")
    fx: float = Field(gt=0, description="focal length x, pixels")
    fy: float = Field(gt=0, description="focal length y, pixels")
    cx: float = Field(description="principal point x, pixels")
    cy: float = Field(description="principal point y, pixels")
    distortion: Distortion | None = None

    @model_validator(mode="after")
    def _principal_point_inside(self) -> "CameraModel":
        if not (0 <= self.cx < self.width and 0 <= self.cy < self.height):
            raise ValueError(
                f"principal point ({self.cx}, {self.cy}) lies outside the {self.width}x{self.height} image"
            )
        return self

    def intrinsics(self) -> CameraIntrinsics:
        return CameraIntrinsics(
            width=self.width,
            height=self.height,
            fx=self.fx,
            fy=self.fy,
            cx=self.cx,
            cy=self.cy,
            distortion=tuple(self.distortion.coeffs) if self.distortion else None,
        )


def check_rigid_transform(value: list[list[float]] | None, name: str) -> list[list[float]] | None:
    """A 4x4 proper rigid transform (rotation block orthonormal, det +1, last row 0 0 0 1), or None."""
    if value is None:
        return value
    matrix = np.asarray(value, dtype=np.float64)
    if matrix.shape != (4, 4):
        raise ValueError(f"{name} must be 4x4, got shape {matrix.shape}")
    rotation = matrix[:3, :3]
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-4) or np.linalg.det(rotation) < 0:
        raise ValueError(f"{name}'s rotation block is not a proper rotation")
    if not np.allclose(matrix[3], [0, 0, 0, 1]):
        raise ValueError(f"{name}'s last row must be [0, 0, 0, 1]")
    return value


class ExtraCamera(BaseModel):
    """One more calibrated RGB-D camera of a capture, besides the reference (top-level) camera.

    Its frames are `cameras/<name>/color|depth/NNNNNN.png`, numbered on their own; ingest pairs
    each reference frame with this camera's frame nearest in time (`ved_data.multicam.pairing`),
    so `timestamps` must be on the reference camera's clock.
    """

    model_config = ConfigDict(extra="allow")
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$", description="folder name under cameras/ (e.g. a serial)")
    camera: CameraModel
    depth_scale: float = Field(gt=0, description="metres per depth unit of this camera")
    T_ref_camera: list[list[float]] = Field(
        description="4x4 extrinsics: maps this camera's points into the reference camera's frame")
    timestamps: list[float] | None = Field(
        default=None, description="per-frame timestamps, seconds, on the reference camera's clock; omitted: "
        "frame_index / fps of the capture")

    @field_validator("T_ref_camera")
    @classmethod
    def _check_extrinsics(cls, value: list[list[float]]) -> list[list[float]]:
        return check_rigid_transform(value, "T_ref_camera")


class CaptureMeta(BaseModel):
    """`capture.json`: how one episode was recorded."""

    model_config = ConfigDict(extra="allow")
    schema_version: int = CAPTURE_SCHEMA_VERSION
    camera: CameraModel
    depth_scale: float = Field(gt=0, description="metres per depth unit (0.001 for millimetres)")
    depth_registered_to_color: Literal[True] = Field(
        description="depth must be registered to the colour camera (pixel-aligned)"
    )
    fps: float = Field(gt=0, description="frames per second of the capture")
    T_base_camera: list[list[float]] | None = Field(
        default=None, description="optional 4x4 camera-to-robot-base extrinsics (maps camera points to base)"
    )
    timestamps: list[float] | None = Field(default=None, description="optional per-frame timestamps, seconds")
    depth_frame_offset: int | None = Field(
        default=None,
        description="depth frame t + offset was captured with colour frame t (recorders that save the two streams "
        "unsynchronized); omitted: ingest estimates it from edge alignment on moving frames; 0: pair as stored",
    )

    # These two are left out of the dump when absent, so that a one-camera capture's stored copy stays byte-identical.
    camera_name: str | None = Field(
        default=None, exclude_if=lambda value: value is None,
        description="optional name of the (reference) camera, e.g. its serial; recorded in the export's provenance")
    cameras: list[ExtraCamera] | None = Field(
        default=None, exclude_if=lambda value: value is None,
        description="optional extra calibrated cameras; the top-level camera is the reference camera, in "
        "whose frame the canonical cloud is fused and the CER posed")

    @field_validator("T_base_camera")
    @classmethod
    def _check_extrinsics(cls, value: list[list[float]] | None) -> list[list[float]] | None:
        return check_rigid_transform(value, "T_base_camera")

    @field_validator("cameras")
    @classmethod
    def _check_camera_names(cls, value: list[ExtraCamera] | None) -> list[ExtraCamera] | None:
        if value is not None:
            names = [c.name for c in value]
            if len(set(names)) != len(names):
                raise ValueError(f"camera names must be unique, got {names}")
        return value


@dataclass(frozen=True)
class ExtraCameraFrames:
    """An extra camera of a raw episode: its calibration and the paths of its frames, in order."""

    meta: ExtraCamera
    color_paths: tuple[Path, ...]
    depth_paths: tuple[Path, ...]
    fps: float

    @property
    def name(self) -> str:
        return self.meta.name

    @property
    def timestamps(self) -> np.ndarray:
        """(T_c,) seconds on the reference clock: the camera's own, else frame_index / fps."""
        if self.meta.timestamps is not None:
            return np.asarray(self.meta.timestamps, dtype=np.float64)
        return np.arange(len(self.color_paths), dtype=np.float64) / self.fps


@dataclass(frozen=True)
class RawEpisode:
    """A validated raw episode: its metadata and the paths of its frames, in order."""

    name: str
    folder: Path
    meta: CaptureMeta
    color_paths: tuple[Path, ...]
    depth_paths: tuple[Path, ...]
    extra_cameras: tuple[ExtraCameraFrames, ...] = ()

    @property
    def num_frames(self) -> int:
        return len(self.color_paths)

    @cached_property
    def timestamps(self) -> np.ndarray:
        """(T,) seconds: the capture's own timestamps, else frame_index / fps."""
        if self.meta.timestamps is not None:
            return np.asarray(self.meta.timestamps, dtype=np.float64)
        return np.arange(self.num_frames, dtype=np.float64) / self.meta.fps

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.meta.camera.intrinsics()

    def read_color(self, index: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB of frame `index`."""
        return read_color(self.color_paths[index], index)

    def read_depth_m(self, index: int) -> np.ndarray:
        """(H, W) float32 depth in metres of frame `index` (0 = no reading)."""
        return read_depth_raw(self.depth_paths[index], index).astype(np.float32) * np.float32(
            self.meta.depth_scale
        )


JPEG_START, JPEG_END = b"\xff\xd8", b"\xff\xd9"
PNG_SIGNATURE, PNG_END = b"\x89PNG\r\n\x1a\n", b"IEND\xaeB`\x82"


#: Signature (8 bytes) + IHDR chunk (25 bytes): the least a PNG holds before its pixels.
PNG_HEADER_BYTES = 33


def _read_image(path: Path, kind: str, frame: int | None) -> np.ndarray:
    """Decode an image file completely, refusing a truncated or corrupt one.

    OpenCV hands back a damaged JPEG decoded anyway (missing rows grey) with only a libjpeg
    warning on the terminal, and a PNG cut after its last pixel row decodes without complaint.
    So the file's own end marker (JPEG EOI, PNG IEND) is checked on the bytes, and libjpeg's
    warnings are read from the decode itself (`_libjpeg_warnings`). Damage inside a complete PNG
    fails its CRC and the decode.
    """
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise CaptureError(f"{kind} image cannot be read (missing file)", path=path, frame=frame) from None
    except OSError as error:
        raise CaptureError(f"{kind} image cannot be read ({error.strerror})", path=path, frame=frame) from None
    is_jpeg = data.startswith(JPEG_START)
    if is_jpeg and not data.rstrip(b"\x00").endswith(JPEG_END):
        raise CaptureError(f"{kind} JPEG is truncated (no end-of-image marker; {len(data)} bytes)", path=path, frame=frame)
    # A PNG too short to hold its header chunk is not an image at all: say so as the header check does.
    if data.startswith(PNG_SIGNATURE) and len(data) > PNG_HEADER_BYTES and not data.endswith(PNG_END):
        raise CaptureError(f"{kind} PNG is truncated (no IEND chunk; {len(data)} bytes)", path=path, frame=frame)
    buffer = np.frombuffer(data, dtype=np.uint8)
    if is_jpeg:
        with _libjpeg_warnings() as warnings:
            image = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED)
        if warnings:
            raise CaptureError(f"{kind} JPEG is corrupt (libjpeg: {warnings[0]})", path=path, frame=frame)
    else:
        image = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED) if data else None
    if image is None:
        raise CaptureError(f"{kind} image cannot be read (corrupt or not an image)", path=path, frame=frame)
    return image


_STDERR_LOCK = threading.Lock()
_stderr_sink = None
LIBJPEG_WARNING_WORDS = ("Corrupt JPEG", "Premature end of JPEG", "Bogus", "Invalid JPEG", "JPEG datastream")


@contextmanager
def _libjpeg_warnings() -> Iterator[list[str]]:
    """Collect what libjpeg prints on file descriptor 2 during the block ("Corrupt JPEG data: ...").

    OpenCV returns no warnings from its JPEG decoder; libjpeg writes them straight to stderr from
    C, so fd 2 is pointed at a reusable temporary file for the one decode (serialised across
    threads). Other native output caught meanwhile is logged at DEBUG.
    """
    global _stderr_sink
    found: list[str] = []
    with _STDERR_LOCK:
        if _stderr_sink is None:
            _stderr_sink = tempfile.TemporaryFile(mode="w+b")
        sink = _stderr_sink
        sink.seek(0)
        sink.truncate()
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(sink.fileno(), 2)
        try:
            yield found
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            text = sink.read().decode(errors="replace")
    for line in text.splitlines():
        if any(word in line for word in LIBJPEG_WARNING_WORDS):
            found.append(line.strip())
        elif line.strip():
            logger.debug("native output while decoding: %s", line)


def read_color(path: Path, frame: int | None = None) -> np.ndarray:
    """Read an 8-bit colour frame as RGB; a clear `CaptureError` if it cannot be read or is truncated."""
    image = _read_image(path, "colour", frame)
    if image.dtype != np.uint8:
        raise CaptureError(f"colour image must be 8-bit, got {image.dtype}", path=path, frame=frame)
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    elif image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth_raw(path: Path, frame: int | None = None) -> np.ndarray:
    """Read a depth frame as its raw uint16 values; a clear `CaptureError` otherwise (truncation included)."""
    image = _read_image(path, "depth", frame)
    if image.dtype != np.uint16 or image.ndim != 2:
        channels = 1 if image.ndim == 2 else image.shape[2]
        raise CaptureError(
            f"depth must be single-channel uint16, got {image.dtype} with {channels} channel(s)",
            path=path,
            frame=frame,
        )
    return image


def load_capture_meta(folder: Path) -> CaptureMeta:
    """Parse and validate `capture.json`, turning every schema problem into one message."""
    path = folder / CAPTURE_FILE
    if not path.is_file():
        raise CaptureError(f"no {CAPTURE_FILE} in the episode folder", path=folder)
    try:
        raw = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise CaptureError(f"not valid JSON ({error})", path=path) from error
    try:
        return CaptureMeta.model_validate(raw)
    except ValidationError as error:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in issue['loc']) or '(root)'}: {issue['msg']}" for issue in error.errors()
        )
        raise CaptureError(f"invalid capture metadata: {problems}", path=path) from error


def _frame_files(folder: Path, suffixes: tuple[str, ...]) -> dict[int, Path]:
    files: dict[int, Path] = {}
    if not folder.is_dir():
        return files
    for path in folder.iterdir():
        if path.suffix.lower() in suffixes and path.stem.isdigit():
            files[int(path.stem)] = path
    return files


def _index_frames(folder: Path) -> tuple[tuple[Path, ...], tuple[Path, ...]]:
    """Pair colour and depth files by frame number and require a gap-free sequence from 0."""
    colors = _frame_files(folder / COLOR_DIR, COLOR_SUFFIXES)
    depths = _frame_files(folder / DEPTH_DIR, DEPTH_SUFFIXES)
    if not colors and not depths:
        raise CaptureError("empty episode: no frames in color/ or depth/", path=folder)
    count = max(max(colors, default=-1), max(depths, default=-1)) + 1
    for index in range(count):
        if index not in colors:
            raise CaptureError("colour frame is missing", path=folder / COLOR_DIR / f"{index:06d}.png", frame=index)
        if index not in depths:
            raise CaptureError("depth frame is missing", path=folder / DEPTH_DIR / f"{index:06d}.png", frame=index)
    return tuple(colors[i] for i in range(count)), tuple(depths[i] for i in range(count))


def _check_timestamps(meta: CaptureMeta | ExtraCamera, count: int, path: Path) -> None:
    if meta.timestamps is None:
        return
    stamps = np.asarray(meta.timestamps, dtype=np.float64)
    if stamps.shape[0] != count:
        raise CaptureError(f"{stamps.shape[0]} timestamps for {count} frames", path=path)
    steps = np.diff(stamps)
    if np.any(steps <= 0):
        bad = int(np.argmax(steps <= 0)) + 1
        raise CaptureError(
            f"timestamps are not strictly increasing ({stamps[bad]:.6f} s after {stamps[bad - 1]:.6f} s)",
            path=path,
            frame=bad,
        )


def open_episode(folder: Path) -> RawEpisode:
    """Validate the episode's metadata and frame index (cheap: no pixels are decoded).

    Per-frame checks (readability, sizes, dtypes) happen in `validate_frames`, which the ingest
    stage runs once and caches. The folder is made absolute (not resolved: a symlinked raw root
    keeps its name), so the frame paths stages store do not depend on the working directory.
    """
    folder = Path(os.path.abspath(folder))
    meta = load_capture_meta(folder)
    color_paths, depth_paths = _index_frames(folder)
    _check_timestamps(meta, len(color_paths), folder / CAPTURE_FILE)
    extra = _index_extra_cameras(folder, meta) if meta.cameras is not None or (folder / CAMERAS_DIR).is_dir() else ()
    return RawEpisode(folder.name, folder, meta, color_paths, depth_paths, extra)


def _index_extra_cameras(folder: Path, meta: CaptureMeta) -> tuple[ExtraCameraFrames, ...]:
    """Index `cameras/<name>/` for every camera `capture.json` lists; folders and list must agree."""
    listed = [c.name for c in meta.cameras or []]
    on_disk = sorted(p.name for p in (folder / CAMERAS_DIR).iterdir() if p.is_dir()) if (folder / CAMERAS_DIR).is_dir() else []
    if sorted(listed) != on_disk:
        raise CaptureError(
            f"mismatched cameras: capture.json lists {len(listed)} extra camera(s) ({', '.join(listed) or 'none'}) but "
            f"{CAMERAS_DIR}/ holds {len(on_disk)} ({', '.join(on_disk) or 'none'})", path=folder / CAPTURE_FILE)
    cameras = []
    for camera in meta.cameras or []:
        camera_folder = folder / CAMERAS_DIR / camera.name
        color_paths, depth_paths = _index_frames(camera_folder)
        _check_timestamps(camera, len(color_paths), camera_folder)
        cameras.append(ExtraCameraFrames(camera, color_paths, depth_paths, meta.fps))
    return tuple(cameras)


def validate_frames(episode: RawEpisode) -> None:
    """Decode every frame once and check it against the metadata (size, dtype, readability)."""
    expected = (episode.meta.camera.height, episode.meta.camera.width)
    for index in range(episode.num_frames):
        color = episode.read_color(index)
        depth = read_depth_raw(episode.depth_paths[index], index)
        if color.shape[:2] != expected:
            raise CaptureError(
                f"colour is {color.shape[1]}x{color.shape[0]} but capture.json says "
                f"{expected[1]}x{expected[0]}",
                path=episode.color_paths[index],
                frame=index,
            )
        if depth.shape != color.shape[:2]:
            raise CaptureError(
                f"depth is {depth.shape[1]}x{depth.shape[0]} but colour is {color.shape[1]}x{color.shape[0]}",
                path=episode.depth_paths[index],
                frame=index,
            )


def discover_episodes(raw_root: Path) -> list[Path]:
    """Episode folders under a raw root: every sub-folder holding a `capture.json`, sorted by name.

    A root that is itself an episode (has a `capture.json`) is treated as a one-episode root.
    """
    raw_root = Path(raw_root)
    if not raw_root.is_dir():
        raise CaptureError("raw root is not a folder", path=raw_root)
    if (raw_root / CAPTURE_FILE).is_file():
        return [raw_root]
    folders = sorted(p for p in raw_root.iterdir() if p.is_dir() and (p / CAPTURE_FILE).is_file())
    if not folders:
        raise CaptureError(f"no episode folders (sub-folders with a {CAPTURE_FILE}) found", path=raw_root)
    return folders


def capture_json_schema() -> dict:
    """The JSON schema of `capture.json`, generated from the model (kept in `schemas/`)."""
    schema = CaptureMeta.model_json_schema()
    schema["$id"] = "https://github.com/ved-data/ved-data/schemas/capture.schema.json"
    schema["title"] = "ved-data raw capture (capture.json)"
    return schema
