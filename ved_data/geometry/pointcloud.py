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

import functools
import logging
import os
import threading
import time
from typing import Any

import cv2
import numpy as np

from ved_data.geometry.camera import CameraIntrinsics, centered_pixel_offsets, check_depth_shape, ray_grid
from ved_data.geometry.voxel import (
    FACE_SNAP_VOXELS,
    PAPER_VOXEL_SIZE_M,
    PAPER_WORKSPACE,
    PointCloudError,
    WorkspaceBox,
    grid_cells,
    voxel_means_of_runs,
)

# Pixels per chunk of the frame path: the per-pixel buffers of a chunk (a few float64 arrays)
# stay in the CPU caches, which on a busy machine was worth more than the extra numpy calls.
CHUNK_PIXELS = 32768
# Depths beyond this (metres; NaN and inf included) are no reading: every pixel enters the run
# prefix sums, and 1e4 m over a 32k-pixel chunk still leaves their differences exact to ~1e-7 m.
PREFIX_SAFE_DEPTH_M = 1e4
# Float32 bit patterns of the positive numbers, in order: 1 = the smallest subnormal, 0x7F800000 = +inf.
_FLOAT32_POSITIVE_BITS = (1, 0x7F800000)
# Three int32 channel sums as one 12-byte item, so that one gather fetches all three.
_RGB_SUMS = np.dtype("V12")
# Frame grids (crop tables, ray factors) cached per camera, workspace and voxel size.
FRAME_GRID_CACHE_SIZE = 8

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
    """`rgbd_to_points` then `voxel_downsample` on the grid anchored at `workspace.min`, without
    building the point list.

    How (the frame path runs once per frame of every episode, so it is built for speed):

    - The crop is a depth interval per pixel. For a fixed pixel, Open3D's x = (u - cx) * z / fx
      (float64) is monotone in z, so "lo <= x <= hi" holds exactly on an interval of float32
      depths; `FrameGrid` finds those intervals once per camera (bisection over float32 values,
      with Open3D's own arithmetic), and a frame is cropped by two float32 comparisons per pixel.
    - Voxel indices are z times a per-column (per-row) factor plus an offset, truncated, in
      float64 (see `FrameGrid`), in chunks of rows whose buffers stay in the CPU caches.
    - Neighbouring pixels of a row in one voxel form a run; every run's sums (x, y, z, colour)
      are differences of one-row prefix sums (`cv2.integral`, several times faster than
      `np.cumsum`), and `voxel_means_of_runs` merges the runs of each voxel.

    The voxel set equals Open3D's on the same grid (tests/test_pointcloud.py); means agree to
    ~1e-12 m (sums are taken in another order).

    Returns:
        xyz: (M, 3) float32 mean position per voxel, rows sorted by voxel key.
        rgb: (M, 3) float32 mean colour per voxel in [0, 1].
    """
    _check_frame(color, depth_m, intrinsics, mask_remove)
    grid = frame_grid(intrinsics, workspace, float(voxel_size))
    depth_m = np.asarray(depth_m, dtype=np.float32)  # as Open3D's Image holds it: the crop is exact for float32
    if not (-PREFIX_SAFE_DEPTH_M <= depth_m.min() and depth_m.max() <= PREFIX_SAFE_DEPTH_M):
        # cropped pixels still enter the prefix sums: NaN, inf or absurd depths would spoil them
        depth_m = np.where(np.abs(depth_m) <= PREFIX_SAFE_DEPTH_M, depth_m, np.float32(0))
    runs = [grid.chunk_runs(color, depth_m, mask_remove, top) for top in range(0, intrinsics.height, grid.rows_per_chunk)]
    keys = np.concatenate([r[0] for r in runs])
    sums = np.concatenate([r[1] for r in runs], axis=1)
    means = voxel_means_of_runs(keys, sums, grid.outside_key)
    xyz = means[:, :3]
    xyz[:, :2] *= grid.voxel_size  # x and y were summed in voxel units
    return xyz.astype(np.float32), (means[:, 3:] * (1.0 / COLOR_SCALE)).astype(np.float32)


@functools.lru_cache(maxsize=FRAME_GRID_CACHE_SIZE)
def frame_grid(intrinsics: CameraIntrinsics, workspace: WorkspaceBox, voxel_size: float) -> "FrameGrid":
    """The `FrameGrid` of a camera, workspace and voxel size (built once, cached)."""
    return FrameGrid(intrinsics, workspace, voxel_size)


class FrameGrid:
    """What the frame path needs that does not change from frame to frame.

    - `z_low`, `z_high`: (H, W) float32, the depths a pixel keeps (crop box, bounds included;
      empty where the box misses the pixel's ray).
    - `x_factor` (1, W) and `y_factor` (H, 1) (both (H, W) with distortion): voxels per metre
      of depth along x and y, so that a pixel's voxel index is trunc(z * factor + offset), with
      offset = FACE_SNAP_VOXELS - workspace.min / voxel (positive inside the box, so truncation is
      the floor). This differs from Open3D's floor((x - min) / voxel) by a few ulps, far inside
      the face nudge (see `voxel.FACE_SNAP_VOXELS`).
    - the linear key (x index major, then y, then z), and `outside_key`, one past the last
      voxel, that marks pixels outside the crop.
    """

    def __init__(self, intrinsics: CameraIntrinsics, workspace: WorkspaceBox, voxel_size: float):
        if not (np.isfinite(voxel_size) and voxel_size > 0):
            raise PointCloudError(f"voxel_size must be a positive number of metres, got {voxel_size}")
        self.voxel_size = voxel_size
        self.width, self.height = intrinsics.width, intrinsics.height
        self.cells = grid_cells(voxel_size, workspace)
        self.outside_key = self.cells[0] * self.cells[1] * self.cells[2]
        if self.outside_key >= 2**31:
            raise PointCloudError(f"the workspace holds {self.outside_key} voxels of {voxel_size} m, more than this grid handles")
        lo, hi = workspace.min_array, workspace.max_array
        # x = offset * z / focal: Open3D's arithmetic without distortion; with it, ray * z (focal 1).
        if intrinsics.has_distortion:
            ray_x, ray_y = ray_grid(intrinsics)
            x_offset, y_offset, fx, fy = ray_x, ray_y, 1.0, 1.0
        else:
            x_offset = np.arange(intrinsics.width, dtype=np.float64)[None, :] - intrinsics.cx
            y_offset = np.arange(intrinsics.height, dtype=np.float64)[:, None] - intrinsics.cy
            fx, fy = intrinsics.fx, intrinsics.fy
        x_low, x_high = _depth_interval(x_offset, fx, lo[0], hi[0])
        y_low, y_high = _depth_interval(y_offset, fy, lo[1], hi[1])
        z_low = max(_float32_at_least(lo[2]), np.nextafter(np.float32(0), np.float32(1)))  # z > 0: a reading
        self.z_low = np.maximum(np.maximum(x_low, y_low), z_low).astype(np.float32)
        self.z_high = np.minimum(np.minimum(x_high, y_high), _float32_at_most(hi[2])).astype(np.float32)
        self.z_low, self.z_high = (np.ascontiguousarray(np.broadcast_to(t, intrinsics.shape)) for t in (self.z_low, self.z_high))
        self.x_factor = x_offset / fx / voxel_size
        self.y_factor = y_offset / fy / voxel_size
        self.y_per_row = self.y_factor.shape[1] == 1
        self.y_factor_flat = np.repeat(self.y_factor[:, 0], intrinsics.width) if self.y_per_row else None
        self.offsets = [FACE_SNAP_VOXELS - float(c) / voxel_size for c in lo]
        self.rows_per_chunk = max(1, CHUNK_PIXELS // intrinsics.width)
        self._local = threading.local()

    def _buffers(self) -> "_ChunkBuffers":
        buffers = getattr(self._local, "buffers", None)
        if buffers is None:
            buffers = self._local.buffers = _ChunkBuffers(self.rows_per_chunk, self.width)
        return buffers

    def chunk_runs(
        self, color: np.ndarray, depth: np.ndarray, mask_remove: np.ndarray | None, top: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Runs of rows top.. top + rows_per_chunk: keys (R,) int32 (`outside_key` for cropped
        pixels) and sums (7, R) float64: points, x / voxel, y / voxel, z, r, g, b."""
        bottom = min(self.height, top + self.rows_per_chunk)
        rows, n = bottom - top, (bottom - top) * self.width
        b = self._buffers().view(rows)
        depth = depth[top:bottom]
        outside, below = b.outside, b.below
        np.greater_equal(depth, self.z_low[top:bottom], out=outside)  # inside, so far (NaN: False)
        np.less_equal(depth, self.z_high[top:bottom], out=below)
        outside &= below
        np.logical_not(outside, out=outside)
        if mask_remove is not None:
            outside |= mask_remove[top:bottom]
        z = b.z
        np.copyto(z, depth)
        x_factor = self.x_factor if self.y_per_row else self.x_factor[top:bottom]
        np.multiply(z, x_factor, out=b.x)
        np.multiply(z, self.y_factor[top:bottom], out=b.y)
        np.multiply(z, 1.0 / self.voxel_size, out=b.k)
        sums = [_prefix_sums(b.x, b.prefix_x), _prefix_sums(z, b.prefix_z)]
        if not self.y_per_row:
            sums.append(_prefix_sums(b.y, b.prefix_y))
        # key = ((ix * cells_y) + iy) * cells_z + iz
        key, index = b.key, b.index
        b.x += self.offsets[0]
        b.y += self.offsets[1]
        b.k += self.offsets[2]
        with np.errstate(invalid="ignore"):  # cropped pixels may hold any depth: their keys are replaced
            np.copyto(key, b.x, casting="unsafe")
            key *= self.cells[1]
            np.copyto(index, b.y, casting="unsafe")
            key += index
            key *= self.cells[2]
            np.copyto(index, b.k, casting="unsafe")
            key += index
        np.copyto(key, self.outside_key, where=outside)
        flat_key = key.reshape(-1)
        boundary = b.boundary
        boundary[0] = True
        np.not_equal(flat_key[1:], flat_key[:-1], out=boundary[1:])
        boundary[:: self.width] = True  # runs never cross rows (y is per row)
        starts = np.flatnonzero(boundary)
        bounds = np.append(starts, n)
        colour_prefix = cv2.integral(color[top:bottom].reshape(1, n, 3), b.prefix_rgb, sdepth=cv2.CV_32S)[1]
        # one 12-byte gather per bound fetches the three channels
        colour = np.diff(np.take(colour_prefix.view(_RGB_SUMS).reshape(-1), bounds).view(np.int32).reshape(-1, 3), axis=0)
        run_sums = np.empty((7, len(starts)))
        run_sums[0] = np.diff(bounds)
        run_sums[1] = np.diff(np.take(sums[0], bounds))
        run_sums[3] = np.diff(np.take(sums[1], bounds))
        if self.y_per_row:
            np.multiply(run_sums[3], np.take(self.y_factor_flat, starts + top * self.width), out=run_sums[2])
        else:
            run_sums[2] = np.diff(np.take(sums[2], bounds))
        run_sums[4:] = colour.T
        return flat_key[starts], run_sums


class _ChunkBuffers:
    """Per-thread buffers of one chunk of rows, reused from frame to frame (no per-frame
    allocation: fresh pages cost more than the arithmetic on them)."""

    def __init__(self, rows: int, width: int):
        n = rows * width
        self.width = width
        self.z, self.x, self.y, self.k = (np.empty((rows, width)) for _ in range(4))
        self.outside, self.below = (np.empty((rows, width), dtype=bool) for _ in range(2))
        self.key, self.index = (np.empty((rows, width), dtype=np.int32) for _ in range(2))
        self.boundary = np.empty(n, dtype=bool)
        self.prefix_x, self.prefix_y, self.prefix_z = (np.empty((2, n + 1)) for _ in range(3))
        self.prefix_rgb = np.empty((2, n + 1, 3), dtype=np.int32)

    def view(self, rows: int) -> "_ChunkBuffers":
        """These buffers cut to `rows` rows (the last chunk of a frame is shorter)."""
        if rows == self.z.shape[0]:
            return self
        view = object.__new__(_ChunkBuffers)
        n = rows * self.width
        for name, array in vars(self).items():
            if name == "width":
                view.width = array
            elif name == "boundary":
                view.boundary = array[:n]
            elif name.startswith("prefix"):
                view.__dict__[name] = array[:, : n + 1]
            else:
                view.__dict__[name] = array[:rows]
        return view


def _prefix_sums(values: np.ndarray, out: np.ndarray) -> np.ndarray:
    """(n + 1,) float64 sums of the first 0..n values of the (rows, W) chunk in row-major order."""
    flat = values.reshape(1, -1)
    return cv2.integral(flat, out, sdepth=cv2.CV_64F)[1]


def _depth_interval(offset: np.ndarray, focal: float, low: float, high: float) -> tuple[np.ndarray, np.ndarray]:
    """Per element of `offset`, the float32 depths z > 0 with low <= offset * z / focal <= high
    (float64, Open3D's order of operations), as the closed interval (first, last); first > last
    where none. The coordinate is monotone in z, so the interval is found by bisection over the
    ordered bit patterns of positive float32 numbers."""
    offset = np.asarray(offset, dtype=np.float64)

    def coordinate(bits: np.ndarray) -> np.ndarray:
        z = bits.astype(np.int32).view(np.float32).astype(np.float64)
        with np.errstate(invalid="ignore"):
            return offset * z / focal

    def first_true(predicate) -> np.ndarray:
        """Smallest bit pattern where the (false → true) predicate holds; +inf's when none."""
        lo = np.full(offset.shape, _FLOAT32_POSITIVE_BITS[0], dtype=np.int64)
        hi = np.full(offset.shape, _FLOAT32_POSITIVE_BITS[1], dtype=np.int64)
        while np.any(lo < hi):
            mid = (lo + hi) // 2
            holds = predicate(coordinate(mid))
            hi = np.where(holds, mid, hi)
            lo = np.where(holds, lo, mid + 1)
        return lo

    rising = offset > 0
    with np.errstate(invalid="ignore"):
        # rising: x >= low from some z on, x <= high up to some z; falling: the other way round
        start = first_true(lambda x: np.where(rising, x >= low, x <= high))
        stop = first_true(lambda x: np.where(rising, x > high, x < low)) - 1
    to_float = lambda bits: bits.astype(np.int32).view(np.float32)  # noqa: E731
    first, last = to_float(start), to_float(stop)
    flat = offset == 0  # x = 0 at every depth
    if np.any(flat):
        keeps = low <= 0.0 <= high
        first = np.where(flat, np.float32(0) if keeps else np.float32(np.inf), first)
        last = np.where(flat, np.float32(np.inf) if keeps else np.float32(0), last)
    return first, last


def _float32_at_least(bound: float) -> np.float32:
    """The smallest float32 >= bound: `d >= it` on float32 d is exactly `float(d) >= bound`."""
    value = np.float32(bound)
    return value if float(value) >= bound else np.nextafter(value, np.float32(np.inf))


def _float32_at_most(bound: float) -> np.float32:
    """The largest float32 <= bound."""
    value = np.float32(bound)
    return value if float(value) <= bound else np.nextafter(value, np.float32(-np.inf))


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
    points and colours back (the same work: same crop, voxel size, colour averaging; its own grid
    anchor, no sentinel); it may use several OpenMP threads (`OMP_NUM_THREADS` is reported).
    The two run alternately, `repeats` times each after a warm-up, so that both see the same load
    on a shared machine; the ratio is taken from each side's best run (the least disturbed one).

    Returns:
        dict with ours_ms, open3d_ms (medians), ours_min_ms, open3d_min_ms, ratio_vs_open3d
        (= open3d_min_ms / ours_min_ms: > 1 means ours is faster), point/voxel counts and the
        settings used.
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
        np.asarray(down.colors, dtype=np.float32)
        return np.asarray(down.points, dtype=np.float32)

    def run_ours() -> np.ndarray:
        return canonical_scene_cloud(color, depth_m, intrinsics, None, workspace, voxel_size)[0]

    runs = {"ours": run_ours, "open3d": run_open3d}
    times: dict[str, list[float]] = {name: [] for name in runs}
    voxels = {name: len(fn()) for name, fn in runs.items() for _ in range(BENCH_WARMUP_RUNS)}
    for _ in range(repeats):
        for name, fn in runs.items():
            start = time.perf_counter()
            fn()
            times[name].append(1e3 * (time.perf_counter() - start))
    points_in = len(rgbd_to_points(color, depth_m, intrinsics, None, workspace)[0])
    figures = {
        "ours_ms": float(np.median(times["ours"])),
        "open3d_ms": float(np.median(times["open3d"])),
        "ours_min_ms": min(times["ours"]),
        "open3d_min_ms": min(times["open3d"]),
        "ratio_vs_open3d": min(times["open3d"]) / min(times["ours"]),
        "points_in_workspace": points_in,
        "voxels_ours": voxels["ours"],
        "voxels_open3d": voxels["open3d"],
        "frame_shape": tuple(depth_m.shape),
        "voxel_size": voxel_size,
        "repeats": repeats,
        "ours_threads": 1,
        "open3d_omp_num_threads": os.environ.get("OMP_NUM_THREADS", "unset (OpenMP default)"),
        "open3d_version": o3d.__version__,
    }
    logger.info(
        "canonical cloud: ours %.2f ms, Open3D %.2f ms per frame (best of %d: x%.2f)",
        figures["ours_min_ms"],
        figures["open3d_min_ms"],
        repeats,
        figures["ratio_vs_open3d"],
    )
    return figures
