"""Pluggable perception backends: who finds the hand landmarks, who draws the embodiment mask.

Why: MediaPipe + depth is the default because its weights can be had here, but better models
(WiLoR for landmarks, SAM2 for masks, as in the paper) or landmarks computed elsewhere must plug
in without touching the stages. A backend is a small object with a ``name`` and one method:

- :class:`LandmarkBackend` — ``detect(frames, fps, episode=None) -> EpisodeLandmarks``;
  ``mediapipe`` (default) and ``precomputed`` (a per-episode JSON or Parquet file following
  ``schemas/landmarks.schema.json``).
- :class:`MaskBackend` — ``mask(frame_index, depth_m, landmarks_px, landmarks_cam, K, color=None)
  -> (mask (H, W) bool, MaskInfo)``; ``depth_region`` (default), ``precomputed`` (one PNG per frame,
  ``{frame_index:06d}.png``, non-zero = embodiment) and ``sam2`` (optional).

Optional backends import their packages lazily and raise
:class:`~ved_data.errors.BackendUnavailableError` with the fix when they cannot run, never an
ImportError at import time. Get one by name with :func:`get_landmark_backend` /
:func:`get_mask_backend`.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import logging
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np

from ved_data.errors import BackendUnavailableError, VedError
from ved_data.perception.landmarks import (
    NUM_LANDMARKS,
    EpisodeLandmarks,
    HandLandmarkerConfig,
    detect_episode_landmarks,
    flag_reasons,
)
from ved_data.perception.masks import MASK_DILATION_PX, MaskConfig, MaskInfo, embodiment_mask

logger = logging.getLogger(__name__)

#: File name pattern of precomputed per-frame mask PNGs.
MASK_PNG_PATTERN = "{frame_index:06d}.png"
#: Parquet schema metadata key holding the episode-level landmark fields (JSON).
PARQUET_METADATA_KEY = b"ved_data.landmarks"
LANDMARK_FILE_SUFFIXES = (".json", ".parquet")


@runtime_checkable
class LandmarkBackend(Protocol):
    """Finds the acting hand's landmarks over one episode."""

    name: str

    def detect(self, frames: Iterable[np.ndarray] | None, fps: float | None,
               episode: str | None = None) -> EpisodeLandmarks: ...


@runtime_checkable
class MaskBackend(Protocol):
    """Draws the embodiment (hand + forearm) mask of one frame."""

    name: str

    def mask(self, frame_index: int, depth_m: np.ndarray, landmarks_px: np.ndarray,
             landmarks_cam: np.ndarray, K: Iterable[float],
             color: np.ndarray | None = None) -> tuple[np.ndarray, MaskInfo]: ...


# --------------------------------------------------------------------------- landmark files


def write_landmarks_file(episode: EpisodeLandmarks, path: Path | str) -> Path:
    """Write ``episode`` as JSON or Parquet (by suffix) following ``schemas/landmarks.schema.json``."""
    path = Path(path)
    data = episode.to_dict()
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".json":
        path.write_text(json.dumps(data, allow_nan=False))
    elif path.suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        t = episode.num_frames
        flat_px = episode.landmarks_px.reshape(t, NUM_LANDMARKS * 2).astype(np.float32)
        flat_world = episode.world_landmarks.reshape(t, NUM_LANDMARKS * 3).astype(np.float32)
        table = pa.table({
            "timestamp_ms": pa.array(episode.timestamps_ms, pa.int64()),
            "landmarks_px": pa.FixedSizeListArray.from_arrays(pa.array(flat_px.reshape(-1), pa.float32()), NUM_LANDMARKS * 2),
            "world_landmarks": pa.FixedSizeListArray.from_arrays(pa.array(flat_world.reshape(-1), pa.float32()), NUM_LANDMARKS * 3),
            "confidence": pa.array(episode.confidence, pa.float32()),
            "handedness": pa.array(episode.handedness.astype(str).tolist(), pa.string()),
            "num_hands": pa.array(episode.num_hands, pa.int8()),
            "flags": pa.array([flag_reasons(int(f)) for f in episode.flag], pa.list_(pa.string())),
        })
        header = {key: data[key] for key in ("schema_version", "source", "fps", "image_size", "hand")}
        table = table.replace_schema_metadata({PARQUET_METADATA_KEY: json.dumps(header).encode()})
        pq.write_table(table, path)
    else:
        raise VedError(f"{path}: landmark files must end in .json or .parquet")
    return path


def _validate_against_schema(data: dict[str, Any], path: Path) -> None:
    """Check ``data`` against ``schemas/landmarks.schema.json`` when ``jsonschema`` is importable."""
    if importlib.util.find_spec("jsonschema") is None:
        return
    import jsonschema

    schema = json.loads(landmarks_schema_path().read_text())
    problems = sorted(jsonschema.Draft202012Validator(schema).iter_errors(data), key=lambda e: list(e.path))
    if problems:
        listed = "; ".join(f"{'/'.join(map(str, e.path)) or '<root>'}: {e.message}" for e in problems[:10])
        raise VedError(f"{path}: does not follow landmarks.schema.json ({len(problems)} problems): {listed}")


def landmarks_schema_path() -> Path:
    """The JSON schema of precomputed landmark files (repository checkout or installed package)."""
    here = Path(__file__).resolve()
    for candidate in (here.parents[2] / "schemas" / "landmarks.schema.json",
                      here.parents[1] / "_data" / "schemas" / "landmarks.schema.json"):
        if candidate.is_file():
            return candidate
    raise VedError("landmarks.schema.json not found next to the package")


def read_landmarks_file(path: Path | str) -> EpisodeLandmarks:
    """Read a JSON or Parquet landmark file (see :func:`write_landmarks_file`), schema-checked."""
    path = Path(path)
    if not path.is_file():
        raise VedError(f"{path}: precomputed landmark file not found")
    if path.suffix == ".json":
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise VedError(f"{path}: not valid JSON ({exc})") from exc
    elif path.suffix == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(path)
        metadata = table.schema.metadata or {}
        if PARQUET_METADATA_KEY not in metadata:
            raise VedError(f"{path}: Parquet file lacks the {PARQUET_METADATA_KEY.decode()!r} metadata")
        data = json.loads(metadata[PARQUET_METADATA_KEY])
        columns = table.to_pydict()

        def nested(flat: list | None, width: int) -> list | None:
            if flat is None or all(v is None or v != v for v in flat):
                return None
            return [[None if v is None or v != v else v for v in flat[i:i + width]] for i in range(0, len(flat), width)]

        data["frames"] = [
            {"timestamp_ms": columns["timestamp_ms"][i],
             "landmarks_px": nested(columns["landmarks_px"][i], 2),
             "world_landmarks": nested(columns["world_landmarks"][i], 3),
             "confidence": columns["confidence"][i], "handedness": columns["handedness"][i],
             "num_hands": columns["num_hands"][i], "flags": columns["flags"][i]}
            for i in range(table.num_rows)
        ]
    else:
        raise VedError(f"{path}: landmark files must end in .json or .parquet")
    _validate_against_schema(data, path)
    return EpisodeLandmarks.from_dict(data)


# --------------------------------------------------------------------------- landmark backends


class MediaPipeLandmarkBackend:
    """MediaPipe Tasks hand landmarker in VIDEO mode (:func:`detect_episode_landmarks`)."""

    name = "mediapipe"

    def __init__(self, config: HandLandmarkerConfig | None = None, **config_fields: Any):
        if config is not None and config_fields:
            raise VedError("mediapipe backend: pass either config= or its fields, not both")
        self.config = config or HandLandmarkerConfig(**config_fields)

    def detect(self, frames: Iterable[np.ndarray] | None, fps: float | None,
               episode: str | None = None) -> EpisodeLandmarks:
        if frames is None or fps is None:
            raise VedError("mediapipe backend: needs the episode's frames and fps")
        return detect_episode_landmarks(frames, fps, self.config)


class PrecomputedLandmarkBackend:
    """Landmarks read from files: ``path`` is one file, or a folder of ``<episode>.json|.parquet``."""

    name = "precomputed"

    def __init__(self, path: Path | str):
        self.path = Path(path)

    def file_for(self, episode: str | None) -> Path:
        if self.path.is_file():
            return self.path
        if episode is None:
            raise VedError(f"{self.path}: a folder of landmark files needs the episode name")
        for suffix in LANDMARK_FILE_SUFFIXES:
            candidate = self.path / f"{episode}{suffix}"
            if candidate.is_file():
                return candidate
        raise VedError(f"{self.path}: no {episode}.json or {episode}.parquet for episode {episode!r}")

    def detect(self, frames: Iterable[np.ndarray] | None = None, fps: float | None = None,
               episode: str | None = None) -> EpisodeLandmarks:
        path = self.file_for(episode)
        landmarks = read_landmarks_file(path)
        if frames is not None and hasattr(frames, "__len__") and len(frames) != landmarks.num_frames:
            raise VedError(f"{path}: {landmarks.num_frames} frames of landmarks for an episode of {len(frames)} frames")
        if fps is not None and abs(fps - landmarks.fps) > 1e-6:
            logger.warning("%s: landmarks were made at %.3f fps, episode is %.3f fps", path, landmarks.fps, fps)
        return landmarks


# --------------------------------------------------------------------------- mask backends


class DepthRegionMaskBackend:
    """The default depth-connected region growing of :func:`~ved_data.perception.masks.embodiment_mask`."""

    name = "depth_region"
    #: `mask` may run on several frames at once (a pure function of its inputs).
    thread_safe = True

    def __init__(self, config: MaskConfig | None = None, **config_fields: Any):
        if config is not None and config_fields:
            raise VedError("depth_region backend: pass either config= or its fields, not both")
        self.config = config or MaskConfig(**config_fields)

    def mask(self, frame_index: int, depth_m: np.ndarray, landmarks_px: np.ndarray,
             landmarks_cam: np.ndarray, K: Iterable[float],
             color: np.ndarray | None = None) -> tuple[np.ndarray, MaskInfo]:
        return embodiment_mask(depth_m, landmarks_px, landmarks_cam, K, self.config, color=color)


def write_mask_pngs(masks: np.ndarray, folder: Path | str, frame_indices: Iterable[int] | None = None) -> list[Path]:
    """Write ``(T, H, W)`` bool masks as 8-bit PNGs (255 = embodiment) named :data:`MASK_PNG_PATTERN`."""
    masks = np.asarray(masks)
    if masks.ndim != 3 or masks.dtype != np.bool_:
        raise VedError(f"write_mask_pngs: expected (T, H, W) bool masks, got {masks.dtype} {masks.shape}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    indices = list(frame_indices) if frame_indices is not None else list(range(masks.shape[0]))
    paths = []
    for index, mask in zip(indices, masks, strict=True):
        path = folder / MASK_PNG_PATTERN.format(frame_index=int(index))
        if not cv2.imwrite(str(path), mask.astype(np.uint8) * 255):
            raise VedError(f"{path}: could not write mask PNG")
        paths.append(path)
    return paths


class PrecomputedMaskBackend:
    """Masks read from a folder of per-frame PNGs (:data:`MASK_PNG_PATTERN`, non-zero = embodiment).

    ``dilation_px`` (default 0) optionally grows them, e.g. to apply the paper's margin to raw
    segmentations made elsewhere.
    """

    name = "precomputed"
    #: `mask` may run on several frames at once (reads one file per call).
    thread_safe = True

    def __init__(self, folder: Path | str, dilation_px: int = 0):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise VedError(f"{self.folder}: precomputed mask folder not found")
        self.dilation_px = int(dilation_px)

    def mask(self, frame_index: int, depth_m: np.ndarray, landmarks_px: np.ndarray | None = None,
             landmarks_cam: np.ndarray | None = None, K: Iterable[float] | None = None,
             color: np.ndarray | None = None) -> tuple[np.ndarray, MaskInfo]:
        path = self.folder / MASK_PNG_PATTERN.format(frame_index=int(frame_index))
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise VedError(f"{path}: mask PNG missing or unreadable (frame {frame_index})")
        if depth_m is not None and image.shape != np.asarray(depth_m).shape:
            raise VedError(f"{path}: mask is {image.shape}, depth is {np.asarray(depth_m).shape} (frame {frame_index})")
        mask = image > 0
        if self.dilation_px > 1:
            mask = cv2.dilate(mask.astype(np.uint8), np.ones((self.dilation_px,) * 2, np.uint8)).astype(bool)
        return mask, MaskInfo("precomputed", 0, int((image > 0).sum()), int(mask.sum()), None)


class Sam2MaskBackend:
    """SAM2 prompted with the landmark pixels (positive points), then dilated like the paper.

    Optional: needs the ``sam2`` package and a local checkpoint + its model config. Nothing is
    downloaded. Without them, construction raises :class:`BackendUnavailableError`.
    """

    name = "sam2"
    #: `mask` may run on several frames at once (one predictor holds the image it was given).
    thread_safe = False

    def __init__(self, checkpoint: Path | str | None = None, model_cfg: str | None = None,
                 device: str = "cpu", dilation_px: int = MASK_DILATION_PX):
        if importlib.util.find_spec("sam2") is None:
            raise BackendUnavailableError(
                "mask backend 'sam2' needs the optional `sam2` package (install SAM2 from its "
                "repository) and a local checkpoint; use the default 'depth_region' backend otherwise")
        if checkpoint is None or model_cfg is None:
            raise BackendUnavailableError(
                "mask backend 'sam2' needs checkpoint=PATH (a downloaded sam2*.pt) and "
                "model_cfg=NAME (e.g. 'configs/sam2.1/sam2.1_hiera_s.yaml')")
        checkpoint = Path(checkpoint)
        if not checkpoint.is_file():
            raise BackendUnavailableError(f"{checkpoint}: SAM2 checkpoint not found")
        build = importlib.import_module("sam2.build_sam")
        predictor_module = importlib.import_module("sam2.sam2_image_predictor")
        self._predictor = predictor_module.SAM2ImagePredictor(build.build_sam2(model_cfg, str(checkpoint), device=device))
        self.dilation_px = int(dilation_px)

    def mask(self, frame_index: int, depth_m: np.ndarray, landmarks_px: np.ndarray,
             landmarks_cam: np.ndarray, K: Iterable[float],
             color: np.ndarray | None = None) -> tuple[np.ndarray, MaskInfo]:
        if color is None:
            raise VedError(f"sam2 backend: frame {frame_index} needs the RGB image (color=...)")
        points = np.asarray(landmarks_px, dtype=np.float32)
        points = points[np.all(np.isfinite(points), axis=1)]
        if points.shape[0] == 0:
            empty = np.zeros(np.asarray(color).shape[:2], dtype=bool)
            return empty, MaskInfo("empty", 0, 0, 0, None)
        self._predictor.set_image(np.asarray(color))
        masks, scores, _ = self._predictor.predict(point_coords=points, point_labels=np.ones(len(points)),
                                                   multimask_output=False)
        region = np.asarray(masks[int(np.argmax(scores))]).astype(bool)
        mask = region
        if self.dilation_px > 1:
            mask = cv2.dilate(region.astype(np.uint8), np.ones((self.dilation_px,) * 2, np.uint8)).astype(bool)
        return mask, MaskInfo("sam2", int(points.shape[0]), int(region.sum()), int(mask.sum()), None)


# --------------------------------------------------------------------------- registry

LANDMARK_BACKENDS: dict[str, Callable[..., LandmarkBackend]] = {
    "mediapipe": MediaPipeLandmarkBackend,
    "precomputed": PrecomputedLandmarkBackend,
}
MASK_BACKENDS: dict[str, Callable[..., MaskBackend]] = {
    "depth_region": DepthRegionMaskBackend,
    "precomputed": PrecomputedMaskBackend,
    "sam2": Sam2MaskBackend,
}


def _build(kind: str, registry: dict[str, Callable[..., Any]], name: str, options: dict[str, Any]) -> Any:
    factory = registry.get(name)
    if factory is None:
        raise VedError(f"unknown {kind} backend {name!r}; available: {', '.join(sorted(registry))}")
    try:
        return factory(**options)
    except TypeError as exc:
        raise VedError(f"{kind} backend {name!r}: bad options {sorted(options)} ({exc})") from exc


def get_landmark_backend(name: str = "mediapipe", **opts: Any) -> LandmarkBackend:
    """A landmark backend by name (``mediapipe``, ``precomputed``) built with ``opts``."""
    return _build("landmark", LANDMARK_BACKENDS, name, opts)


def get_mask_backend(name: str = "depth_region", **opts: Any) -> MaskBackend:
    """A mask backend by name (``depth_region``, ``precomputed``, ``sam2``) built with ``opts``."""
    return _build("mask", MASK_BACKENDS, name, opts)
