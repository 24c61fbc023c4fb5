"""One canonical scene cloud from several cameras, in the reference camera's frame.

Each camera's frame is deprojected, its embodiment pixels dropped (its own mask), moved into the
reference frame with its extrinsics, and all points are concatenated; the workspace crop and the
voxel grid (anchored at the workspace's min corner, `ved_data.geometry.voxel`) are applied once,
to the union, so a surface seen by two cameras gives one voxel, not two offset copies. The CER
is then appended as for one camera (it is posed in the reference frame already).

This is the plain path (a point list per camera, `voxel_average_columns`), not the one-camera frame
path of `canonical_scene_cloud`, whose crop and grid tables assume one camera at the grid's
frame. With the reference camera alone it gives the same voxels (tests/test_multicam.py).
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ved_data import artifacts
from ved_data.canonical_frame import CanonicalFrame, FrameSettings
from ved_data.capture import CaptureMeta
from ved_data.errors import StageError
from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE
from ved_data.geometry.camera import CameraIntrinsics, deproject_depth
from ved_data.geometry.voxel import WorkspaceBox, voxel_average_columns
from ved_data.multicam.frames import CAMERA_MASKS_FILE, CameraFrames, load_cameras
from ved_data.multicam.geometry import transform_points

COLOR_SCALE = 255.0
REFERENCE = ""  # the reference camera's key among the mask streams (no extra camera has an empty name)


@dataclass(frozen=True)
class CameraView:
    """One camera's frame for fusion: colour, depth (m), intrinsics, embodiment mask (None = keep all),
    and the 4x4 transform of its points into the reference frame (identity for the reference)."""

    color: np.ndarray
    depth_m: np.ndarray
    intrinsics: CameraIntrinsics
    mask_remove: np.ndarray | None
    T_ref_camera: np.ndarray


def camera_points(view: CameraView, workspace: WorkspaceBox) -> tuple[np.ndarray, ...]:
    """x, y, z (N,) float64 in the reference frame and r, g, b (N,) uint8 of the view's pixels with a
    reading, outside its mask and inside the workspace (the crop is in the reference frame)."""
    points = deproject_depth(np.asarray(view.depth_m, dtype=np.float32), view.intrinsics).reshape(-1, 3)
    keep = points[:, 2] > 0  # NaN fails too
    if view.mask_remove is not None:
        keep &= ~view.mask_remove.reshape(-1)
    pixels = np.flatnonzero(keep)
    points = points[pixels]
    T = np.asarray(view.T_ref_camera, dtype=np.float64)
    if not np.array_equal(T, np.eye(4)):  # the reference camera's own points need no transform
        points = transform_points(T, points)
    x, y, z = (np.ascontiguousarray(points[:, axis]) for axis in range(3))
    lo, hi = workspace.min_array, workspace.max_array
    inside = np.flatnonzero((x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]) & (z >= lo[2]) & (z <= hi[2]))
    colors = view.color.reshape(-1, 3)[pixels[inside]]
    return x[inside], y[inside], z[inside], colors[:, 0], colors[:, 1], colors[:, 2]


def fused_scene_cloud(views: list[CameraView], workspace: WorkspaceBox, voxel_size: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Every view's points in the reference frame, cropped to `workspace` and voxelized once.

    Returns (M, 3) float32 xyz and (M, 3) float32 rgb in [0, 1], rows sorted by voxel key, as
    `canonical_scene_cloud` returns them for one camera (colour means taken on 0-255, then scaled, as it does).
    """
    parts = [camera_points(view, workspace) for view in views]
    if not parts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    x, y, z, r, g, b = (np.concatenate([part[i] for part in parts]) for i in range(6))
    xyz, rgb = voxel_average_columns(x, y, z, (r, g, b), voxel_size, workspace.min_array)
    return xyz.astype(np.float32), (rgb * (1.0 / COLOR_SCALE)).astype(np.float32)


def with_scene(frame: CanonicalFrame, xyz: np.ndarray, rgb: np.ndarray) -> CanonicalFrame:
    """`frame` with its scene rows replaced by (xyz, rgb), its CER rows kept after them."""
    cer = frame.points[frame.scene_points:, :3]
    points = np.zeros((len(xyz) + len(cer), 6), dtype=np.float32)
    points[: len(xyz), :3], points[: len(xyz), 3:], points[len(xyz):, :3] = xyz, rgb, cer
    labels = np.full(len(points), LABEL_SCENE, dtype=np.uint8)
    labels[len(xyz):] = LABEL_CER
    return dataclasses.replace(frame, points=points, labels=labels, scene_points=len(xyz))


class CameraFusion:
    """The canonical stage's multi-camera step: per kept reference row, in increasing order, the
    fused scene cloud of the reference frame and every extra camera paired with it.

    It reads every camera's mask stream itself (the reference's `masks.bin` included), so the
    stage calls it with the reference's decoded frame and its canonical frame only, from its one
    in-order loop over written frames (whatever computes those frames, a thread pool included).
    """

    def __init__(self, ingest_dir: Path, masks_dir: Path, meta: CaptureMeta, settings: FrameSettings):
        self.cameras: list[CameraFrames] = load_cameras(ingest_dir, meta)
        self.settings = settings
        self.counts: Counter = Counter()
        self._streams: dict[str, Iterator[np.ndarray]] = {}
        self._rows: dict[str, int] = {}
        self._current: dict[str, np.ndarray] = {}
        if settings.remove_embodiment:
            paths = {REFERENCE: masks_dir / artifacts.MASKS_FILE}
            paths |= {camera.name: masks_dir / CAMERA_MASKS_FILE.format(name=camera.name) for camera in self.cameras}
            for name, path in paths.items():
                if not path.is_file():
                    raise StageError(f"{path}: no masks for camera {name or 'reference'} (re-run ingest: the masks stage makes them)")
                self._streams[name] = artifacts.iter_masks(path)
                self._rows[name] = -1

    def _mask(self, name: str, row: int) -> np.ndarray | None:
        """Camera `name`'s mask of reference row `row` (rows asked in increasing order), None without masks."""
        if not self.settings.remove_embodiment:
            return None
        while self._rows[name] < row:
            mask = next(self._streams[name], None)
            if mask is None:
                raise StageError(f"masks of camera {name or 'reference'}: fewer frames than the episode (row {row})")
            self._current[name] = mask
            self._rows[name] += 1
        if self._rows[name] != row:
            raise StageError(f"fusion asked for row {row} after row {self._rows[name]} (rows must come in order)")
        return self._current[name]

    def fuse(self, row: int, frame: CanonicalFrame, color: np.ndarray, depth_m: np.ndarray,
             intrinsics: CameraIntrinsics) -> CanonicalFrame:
        """`frame` (the reference camera's canonical frame of `row`) with its scene cloud fused over all cameras."""
        views = [CameraView(color, depth_m, intrinsics, self._mask(REFERENCE, row), np.eye(4))]
        for camera in self.cameras:
            mask = self._mask(camera.name, row)
            pair = camera.read(row)
            if pair is None:
                self.counts[f"frames_without_camera_{camera.name}"] += 1
                continue
            views.append(CameraView(pair[0], pair[1], camera.intrinsics, mask, camera.T_ref_camera))
        self.counts["fused_frames"] += 1
        self.counts["fused_views_total"] += len(views)
        xyz, rgb = fused_scene_cloud(views, self.settings.workspace, self.settings.voxel_size)
        return with_scene(frame, xyz, rgb)
