"""The frame tables of extra cameras: which of a camera's frames goes with each reference frame.

Ingest writes one table per extra camera beside its own `frames.parquet` (`camera_<name>.parquet`,
one row per reference row: the camera's frame paths, empty where it has no partner within the
tolerance, and the time difference), so the masks and canonical stages read pairs, never timestamps.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ved_data import artifacts
from ved_data.capture import CameraModel, CaptureMeta, ExtraCamera, RawEpisode
from ved_data.errors import CaptureError
from ved_data.geometry.camera import CameraIntrinsics
from ved_data.multicam.pairing import PairingConfig, nearest_frames

logger = logging.getLogger(__name__)

CAMERA_TABLE = "camera_{name}.parquet"
CAMERA_MASKS_FILE = "masks_{name}.bin"  # the masks stage's mask stream of each extra camera
NO_PARTNER = ""


def write_camera_tables(episode: RawEpisode, reference_rows: np.ndarray, output: Path,
                        config: PairingConfig = PairingConfig()) -> dict[str, int]:
    """Pair every extra camera with the reference rows `reference_rows` (indices into the episode's
    frames) and write its table into `output`; returns counters (unpaired reference frames per camera).

    A camera with no frame within the tolerance of any reference frame is an error (its clock is
    not the reference's, or its timestamps are wrong): one message naming it and both time spans.
    """
    reference_s = episode.timestamps[reference_rows]
    tolerance = config.tolerance_s(episode.meta.fps)
    counts: dict[str, int] = {}
    for camera in episode.extra_cameras:
        stamps = camera.timestamps
        index, dt = nearest_frames(reference_s, stamps, tolerance)
        paired = index >= 0
        folder = episode.folder / "cameras" / camera.name
        if not paired.any():
            raise CaptureError(
                f"camera {camera.name}: no frame within {tolerance * 1000:.1f} ms of any reference frame (its "
                f"timestamps span {stamps[0]:.3f}-{stamps[-1]:.3f} s, the reference's {reference_s[0]:.3f}-"
                f"{reference_s[-1]:.3f} s): are its timestamps on the reference camera's clock?", path=folder)
        unpaired = int((~paired).sum())
        if unpaired:
            first = int(np.argmax(~paired))
            logger.warning("%s: camera %s has no frame within %.1f ms of %d reference frame(s) (first: frame %d at "
                           "%.3f s); those frames use the other cameras", episode.name, camera.name, tolerance * 1000,
                           unpaired, first, reference_s[first])
        artifacts.write_table(output / CAMERA_TABLE.format(name=camera.name), {
            "frame_index": np.arange(len(reference_rows), dtype=np.int64),
            "camera_frame": index,
            "color_path": np.asarray([str(camera.color_paths[i]) if i >= 0 else NO_PARTNER for i in index]),
            "depth_path": np.asarray([str(camera.depth_paths[i]) if i >= 0 else NO_PARTNER for i in index]),
            "dt_s": dt,
        })
        counts[f"camera_{camera.name}_unpaired"] = unpaired
    counts["extra_cameras"] = len(episode.extra_cameras)
    return counts


@dataclass(frozen=True)
class CameraFrames:
    """An extra camera as the later stages see it: calibration, extrinsics and its paired frames."""

    meta: ExtraCamera
    table: dict[str, np.ndarray]

    @property
    def name(self) -> str:
        return self.meta.name

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.meta.camera.intrinsics()

    @property
    def camera(self) -> CameraModel:
        return self.meta.camera

    @property
    def T_ref_camera(self) -> np.ndarray:
        return np.asarray(self.meta.T_ref_camera, dtype=np.float64)

    def paired(self, row: int) -> bool:
        return int(self.table["camera_frame"][row]) >= 0

    def read(self, row: int) -> tuple[np.ndarray, np.ndarray] | None:
        """(colour RGB uint8, depth metres float32) of the camera's frame paired with reference row `row`, or None."""
        from ved_data.capture import read_color, read_depth_raw

        frame = int(self.table["camera_frame"][row])
        if frame < 0:
            return None
        color = read_color(Path(self.table["color_path"][row]), frame)
        depth = read_depth_raw(Path(self.table["depth_path"][row]), frame).astype(np.float32) * np.float32(self.meta.depth_scale)
        return color, depth


def load_cameras(ingest_dir: Path, meta: CaptureMeta) -> list[CameraFrames]:
    """The extra cameras of an ingested episode (empty for a one-camera capture)."""
    cameras = []
    for camera in meta.cameras or []:
        path = ingest_dir / CAMERA_TABLE.format(name=camera.name)
        if not path.is_file():
            raise CaptureError(f"no frame table for camera {camera.name} (re-run ingest)", path=path)
        cameras.append(CameraFrames(camera, artifacts.load_table(path)))
    return cameras
