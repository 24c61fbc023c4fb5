"""RGB-D frame → cropped, embodiment-free, voxelized coloured point cloud (the policy's scene input).

This is the paper's preprocessing (appendix): deproject the registered depth, drop pixels with no
reading, drop the embodiment's pixels (the hand/arm mask), crop to the fixed workspace box in the
camera frame and voxelize at 5 mm on a grid anchored at the box's min corner. It runs once per
frame of every episode, so it is vectorized numpy on one core, with no Open3D object in the loop.

Open3D's own path (`create_from_rgbd_image` → `crop` → `voxel_down_sample`) is the reference
the tests compare against; `open3d_scene_cloud` builds it on our grid and
`benchmark_canonical_vs_open3d` times both.
"""

from __future__ import annotations

import logging
import os
import time
from typing import Any

import numpy as np

from ved_data.geometry.camera import CameraIntrinsics, centered_pixel_offsets, check_depth_shape, ray_grid
from ved_data.geometry.voxel import (
    PAPER_VOXEL_SIZE_M,
    PAPER_WORKSPACE,
    PointCloudError,
    WorkspaceBox,
    VoxelRuns,
    rgb_lanes,
)

# Pixels per chunk of the frame path: the per-pixel temporaries of a chunk (a few float64 arrays)
# stay in the CPU caches, which on a busy machine was worth more than the extra numpy calls.
CHUNK_PIXELS = 32768

logger = logging.getLogger(__name__)

__all__ = [
    "WorkspaceBox",
    "PAPER_WORKSPACE",
    "rgbd_to_points",
    "canonical_scene_cloud",
    "open3d_scene_cloud",
    "benchmark_canonical_vs_open3d",
]

COLOR_SCALE = 255.0  # uint8 colour → [0, 1]
BENCH_WARMUP_RUNS = 2
# A colour no real frame produces for Open3D's anchor sentinel point (removed again afterwards).
_SENTINEL_RGB = (1.0, 0.0, 1.0)


def _check_frame(
    color: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics, mask_remove: np.ndarray | None
) -> None:
    check_depth_shape(depth_m, intrinsics)
    if color.shape != (*intrinsics.shape, 3) or color.dtype != np.uint8:
        raise PointCloudError(
            f"color must be (H, W, 3) = {(*intrinsics.shape, 3)} uint8, got {color.shape} {color.dtype}"
        )
    if mask_remove is not None and (mask_remove.shape != intrinsics.shape or mask_remove.dtype != np.bool_):
        raise PointCloudError(
            f"mask_remove must be (H, W) = {intrinsics.shape} bool, "
            f"got {mask_remove.shape} {mask_remove.dtype}"
        )


def _points_in_workspace(
    color: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    mask_remove: np.ndarray | None,
    workspace: WorkspaceBox,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """x, y, z (N,) float64 and (N, 3) uint8 colours of the kept pixels, in row-major pixel order.

    Deprojects the whole frame (two multiplications per pixel), then one combined keep-mask and
    one gather: measured faster than filtering on z first. Without distortion x and y use
    Open3D's arithmetic, (u - cx) * z / fx, so points agree bit for bit with `create_from_rgbd_image`.
    """
    x, y, z, keep = _deproject_frame(depth_m, intrinsics, mask_remove, workspace)
    index = np.flatnonzero(keep)
    rgb = np.take(color.reshape(-1, 3), index, axis=0)
    return np.take(x, index), np.take(y, index), np.take(z, index), rgb


def _deproject_frame(
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    mask_remove: np.ndarray | None,
    workspace: WorkspaceBox,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """x, y, z (H*W,) float64 of every pixel, and keep (H*W,) bool: valid, unmasked, in the box."""
    lo, hi = workspace.min_array, workspace.max_array
    z = depth_m.reshape(-1).astype(np.float64)
    if intrinsics.has_distortion:
        ray_x, ray_y = ray_grid(intrinsics)
        x = ray_x.reshape(-1) * z
        y = ray_y.reshape(-1) * z
    else:
        u_offset, v_offset = centered_pixel_offsets(intrinsics)
        x = u_offset * z / intrinsics.fx
        y = v_offset * z / intrinsics.fy
    # z > 0 drops missing readings (NaN fails every comparison too); bounds are inclusive.
    keep = (z > 0) & (z >= lo[2]) & (z <= hi[2]) & (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1])
    if mask_remove is not None:
        keep &= ~mask_remove.reshape(-1)
    return x, y, z, keep


def rgbd_to_points(
    color: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    mask_remove: np.ndarray | None = None,
    workspace: WorkspaceBox = PAPER_WORKSPACE,
) -> tuple[np.ndarray, np.ndarray]:
    """Coloured camera-frame points of one RGB-D frame, embodiment removed, cropped to the box.

    Args:
        color: (H, W, 3) uint8 colour image registered to the depth (channel order is kept).
        depth_m: (H, W) float depth in metres; 0 or NaN = no reading.
        intrinsics: the camera (with distortion, rays are undistorted).
        mask_remove: (H, W) bool, True on pixels to drop (the embodiment); None keeps all.
        workspace: crop box in the camera frame, bounds included.

    Returns:
        xyz: (N, 3) float32 points, metres, in row-major pixel order.
        rgb: (N, 3) float32 colours in [0, 1].
    """
    _check_frame(color, depth_m, intrinsics, mask_remove)
    x, y, z, rgb = _points_in_workspace(color, depth_m, intrinsics, mask_remove, workspace)
    xyz = np.stack([x, y, z], axis=1).astype(np.float32)
    return xyz, rgb.astype(np.float32) / np.float32(COLOR_SCALE)


def canonical_scene_cloud(
    color: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    mask_remove: np.ndarray | None = None,
    workspace: WorkspaceBox = PAPER_WORKSPACE,
    voxel_size: float = PAPER_VOXEL_SIZE_M,
) -> tuple[np.ndarray, np.ndarray]:
    """`rgbd_to_points` then `voxel_downsample` on the grid anchored at `workspace.min`.

    Voxel keys are computed from the float64 points (before the float32 cast), exactly as
    Open3D does, so the voxel set equals Open3D's on the same grid.

    Returns:
        xyz: (M, 3) float32 mean position per voxel, rows sorted by voxel key.
        rgb: (M, 3) float32 mean colour per voxel in [0, 1].
    """
    _check_frame(color, depth_m, intrinsics, mask_remove)
    lo, hi = workspace.min_array, workspace.max_array
    runs = VoxelRuns(voxel_size, workspace)
    lanes_all = rgb_lanes(color)
    rows = max(1, CHUNK_PIXELS // intrinsics.width)
    for top in range(0, intrinsics.height, rows):
        first = top * intrinsics.width
        chunk = slice(first, min(intrinsics.height, top + rows) * intrinsics.width)
        index = _depth_candidates(depth_m, mask_remove, workspace, chunk)
        x, y, z = _deproject_pixels(depth_m, intrinsics, index)
        inside = x >= lo[0]
        inside &= x <= hi[0]
        inside &= y >= lo[1]
        inside &= y <= hi[1]
        runs.add_pixels(x, y, z, inside, lanes_all[index])
    xyz_voxel, rgb_voxel = runs.means()
    return xyz_voxel.astype(np.float32), (rgb_voxel / COLOR_SCALE).astype(np.float32)


def _float32_at_least(bound: float) -> np.float32:
    """The smallest float32 >= bound: `d >= it` on float32 d is exactly `float(d) >= bound`."""
    value = np.float32(bound)
    return value if float(value) >= bound else np.nextafter(value, np.float32(np.inf))


def _float32_at_most(bound: float) -> np.float32:
    """The largest float32 <= bound."""
    value = np.float32(bound)
    return value if float(value) <= bound else np.nextafter(value, np.float32(-np.inf))


def _depth_candidates(
    depth_m: np.ndarray, mask_remove: np.ndarray | None, workspace: WorkspaceBox, chunk: slice = slice(None)
) -> np.ndarray:
    """(N,) row-major indices (into the whole frame) of the pixels of `chunk` with a depth reading
    inside the box's z range, not masked.

    The crop on z needs no deprojection, so it runs first, on the float32 depth (thresholds
    rounded so that the comparison is exact in float64): every later pass touches only these pixels.
    """
    lo, hi = workspace.min_array, workspace.max_array
    depth = depth_m.reshape(-1)[chunk]
    if depth.dtype != np.float32:
        if depth.dtype != np.float64:
            depth = depth.astype(np.float64)
        keep = (depth >= lo[2]) & (depth <= hi[2])
    else:
        keep = depth >= _float32_at_least(lo[2])
        keep &= depth <= _float32_at_most(hi[2])
    if lo[2] <= 0:
        keep &= depth > 0  # 0 = no reading (NaN already fails every comparison)
    if mask_remove is not None:
        keep &= ~mask_remove.reshape(-1)[chunk]
    index = np.flatnonzero(keep)
    if chunk.start:
        index += chunk.start
    return index


def _deproject_pixels(
    depth_m: np.ndarray, intrinsics: CameraIntrinsics, index: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, z (N,) float64 of the pixels `index` (Open3D's arithmetic without distortion)."""
    z = depth_m.reshape(-1)[index].astype(np.float64)
    if intrinsics.has_distortion:
        ray_x, ray_y = ray_grid(intrinsics)
        return ray_x.reshape(-1)[index] * z, ray_y.reshape(-1)[index] * z, z
    u_offset, v_offset = centered_pixel_offsets(intrinsics)
    x = u_offset[index] * z
    x /= intrinsics.fx
    y = v_offset[index] * z
    y /= intrinsics.fy
    return x, y, z


def open3d_scene_cloud(
    color: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    workspace: WorkspaceBox = PAPER_WORKSPACE,
    voxel_size: float = PAPER_VOXEL_SIZE_M,
    anchor_at_workspace: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The same cloud through Open3D's own path, for parity checks and benchmarks.

    `create_from_rgbd_image` → `crop(AxisAlignedBoundingBox)` → `voxel_down_sample`. Open3D
    anchors its grid at `min_bound - voxel/2` of the cloud it is given. With
    `anchor_at_workspace`, one sentinel point is added at `workspace.min - voxel/2` after the
    crop: it is then the cloud's min bound on every axis (all cropped points are >= workspace.min),
    so Open3D's anchor becomes `workspace.min - voxel`, exactly one voxel below ours — the same
    lattice. The sentinel sits alone in its voxel (every real point is at least half a voxel
    above it on each axis) and that voxel is removed from the result. Ignores distortion (Open3D's
    pinhole model has none); no embodiment mask (zero the depth there instead).

    Returns:
        xyz: (M, 3) float64, rgb: (M, 3) float64 in [0, 1], in Open3D's (unordered) output order.
    """
    import open3d as o3d  # heavy import, only for parity checks and benchmarks

    check_depth_shape(depth_m, intrinsics)
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(color)),
        o3d.geometry.Image(np.ascontiguousarray(depth_m, dtype=np.float32)),
        depth_scale=1.0,
        depth_trunc=float(np.inf),
        convert_rgb_to_intensity=False,
    )
    pinhole = o3d.camera.PinholeCameraIntrinsic(
        intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    )
    cloud = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, pinhole)
    cloud = cloud.crop(o3d.geometry.AxisAlignedBoundingBox(workspace.min_array, workspace.max_array))
    sentinel = workspace.min_array - voxel_size / 2
    if anchor_at_workspace:
        cloud.points.append(sentinel)
        cloud.colors.append(np.asarray(_SENTINEL_RGB))
    down = cloud.voxel_down_sample(voxel_size)
    xyz, rgb = np.asarray(down.points), np.asarray(down.colors)
    if anchor_at_workspace:
        real = ~np.all(xyz == sentinel, axis=1)
        xyz, rgb = xyz[real], rgb[real]
    return xyz, rgb


def benchmark_canonical_vs_open3d(
    color: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    workspace: WorkspaceBox = PAPER_WORKSPACE,
    voxel_size: float = PAPER_VOXEL_SIZE_M,
    repeats: int = 20,
) -> dict[str, Any]:
    """Per-frame time of `canonical_scene_cloud` vs Open3D's path on one frame, in one run.

    Ours is numpy on one thread. Open3D's path is timed as a user would run it from numpy
    arrays: wrap the images, `create_from_rgbd_image`, `crop`, `voxel_down_sample` and read the
    points back (its own grid anchor, no sentinel); it may use several OpenMP threads
    (`OMP_NUM_THREADS` is reported). Medians over `repeats` runs after a warm-up.

    Returns:
        dict with ours_ms, open3d_ms (medians), ratio_vs_open3d (= open3d_ms / ours_ms: > 1 means
        ours is faster), the min times, point/voxel counts and the settings used.
    """
    import open3d as o3d

    if repeats < 1:
        raise PointCloudError(f"repeats must be >= 1, got {repeats}")
    pinhole = o3d.camera.PinholeCameraIntrinsic(
        intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy
    )
    box = o3d.geometry.AxisAlignedBoundingBox(workspace.min_array, workspace.max_array)

    def run_open3d() -> np.ndarray:
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(color)),
            o3d.geometry.Image(np.ascontiguousarray(depth_m, dtype=np.float32)),
            depth_scale=1.0,
            depth_trunc=float(np.inf),
            convert_rgb_to_intensity=False,
        )
        cloud = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, pinhole).crop(box)
        down = cloud.voxel_down_sample(voxel_size)
        return np.asarray(down.points, dtype=np.float32)

    def run_ours() -> np.ndarray:
        return canonical_scene_cloud(color, depth_m, intrinsics, None, workspace, voxel_size)[0]

    def median_ms(fn: Any) -> tuple[float, float, int]:
        for _ in range(BENCH_WARMUP_RUNS):
            result = fn()
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            result = fn()
            times.append(time.perf_counter() - start)
        return 1e3 * float(np.median(times)), 1e3 * float(np.min(times)), len(result)

    ours_ms, ours_min_ms, ours_voxels = median_ms(run_ours)
    o3d_ms, o3d_min_ms, o3d_voxels = median_ms(run_open3d)
    points_in = len(rgbd_to_points(color, depth_m, intrinsics, None, workspace)[0])
    figures = {
        "ours_ms": ours_ms,
        "open3d_ms": o3d_ms,
        "ratio_vs_open3d": o3d_ms / ours_ms,
        "ours_min_ms": ours_min_ms,
        "open3d_min_ms": o3d_min_ms,
        "points_in_workspace": points_in,
        "voxels_ours": ours_voxels,
        "voxels_open3d": o3d_voxels,
        "frame_shape": tuple(depth_m.shape),
        "voxel_size": voxel_size,
        "repeats": repeats,
        "ours_threads": 1,
        "open3d_omp_num_threads": os.environ.get("OMP_NUM_THREADS", "unset (OpenMP default)"),
        "open3d_version": o3d.__version__,
    }
    logger.info(
        "canonical cloud: ours %.2f ms, Open3D %.2f ms per frame (x%.2f)",
        ours_ms,
        o3d_ms,
        figures["ratio_vs_open3d"],
    )
    return figures
