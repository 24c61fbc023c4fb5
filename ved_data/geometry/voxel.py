"""Voxel-grid downsampling on a grid anchored at a fixed origin.

The policy sees clouds voxelized at 5 mm (paper, appendix). The grid is anchored at a *fixed*
origin — by default the min corner of the workspace crop — and not at each cloud's own minimum
(Open3D's `voxel_down_sample` anchors at `min_bound - voxel/2` of the cloud it is given), so
that a static surface falls into the same voxels in every frame of an episode and a CER placed
later lines up with the scene's grid. Each occupied voxel becomes one point: the mean position
and the mean colour of the points inside it, which is what Open3D returns as well.

Implementation: integer voxel keys → one linear key per point → a voxel id per point →
`np.bincount` sums per voxel. Whole RGB-D frames (`pointcloud.canonical_scene_cloud`) first sum
runs of neighbouring pixels that share a voxel, and `voxel_means_of_runs` merges the runs, so no
sort or hash touches every point. Output rows are sorted by voxel key (x index major, then
y, then z), so results are deterministic and comparable across runs.

The workspace box lives here too because it is both the crop and the grid's anchor.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ved_data.errors import VedError

logger = logging.getLogger(__name__)

# The method paper's preprocessing (appendix "Implementation Details"): 5 mm voxels and the crop
# [-0.5, 0.5] x [-0.6, 0.4] x [0.3, 1.3] m in the camera frame.
PAPER_VOXEL_SIZE_M = 0.005
PAPER_WORKSPACE_MIN_M = (-0.5, -0.6, 0.3)
PAPER_WORKSPACE_MAX_M = (0.5, 0.4, 1.3)
# Points whose coordinate lies exactly on a voxel face in real arithmetic (e.g. z = 0.875 m from
# millimetre depth, with the face at 0.3 + 115 * 0.005) can land a rounding error (~1e-13 voxel)
# below it in float64; this nudge, in voxel units (5 pm at 5 mm), puts them in the upper voxel
# as the half-open cell definition says, whatever the origin's binary rounding.
FACE_SNAP_VOXELS = 1e-9
# Linear keys fit in int32 (faster sort) while the occupied key box has fewer cells than this.
_INT32_KEY_LIMIT = 2**31 - 1


class PointCloudError(VedError, ValueError):
    """A point array, a voxel size or a workspace box has the wrong shape or value."""


@dataclass(frozen=True)
class WorkspaceBox:
    """Axis-aligned box in the camera frame, metres: the crop, and the voxel grid's anchor (`min`).

    Bounds are inclusive on both sides, as in Open3D's `AxisAlignedBoundingBox.crop`.
    """

    min: tuple[float, float, float] = PAPER_WORKSPACE_MIN_M
    max: tuple[float, float, float] = PAPER_WORKSPACE_MAX_M

    def __post_init__(self) -> None:
        lo = tuple(float(c) for c in self.min)
        hi = tuple(float(c) for c in self.max)
        if len(lo) != 3 or len(hi) != 3:
            raise PointCloudError(f"workspace min and max must have 3 values, got {self.min} and {self.max}")
        if not all(a < b for a, b in zip(lo, hi)):
            raise PointCloudError(f"workspace min {lo} must be below max {hi} on every axis")
        object.__setattr__(self, "min", lo)
        object.__setattr__(self, "max", hi)

    @property
    def min_array(self) -> np.ndarray:
        """(3,) float64 min corner."""
        return np.asarray(self.min, dtype=np.float64)

    @property
    def max_array(self) -> np.ndarray:
        """(3,) float64 max corner."""
        return np.asarray(self.max, dtype=np.float64)

    def contains(self, xyz: np.ndarray) -> np.ndarray:
        """(N,) bool: which of the (N, 3) points lie inside the box (bounds included)."""
        xyz = check_points(xyz, "xyz")
        lo, hi = self.min_array, self.max_array
        return np.all((xyz >= lo) & (xyz <= hi), axis=1)


PAPER_WORKSPACE = WorkspaceBox()


def check_points(xyz: np.ndarray, name: str) -> np.ndarray:
    """Return `xyz` as an array after checking that it is (N, 3); raise `PointCloudError` if not."""
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise PointCloudError(f"{name} must be (N, 3), got shape {xyz.shape}")
    return xyz


def voxel_keys(xyz: np.ndarray, voxel_size: float, origin: np.ndarray) -> np.ndarray:
    """(N, 3) int64 voxel index of each of the (N, 3) points on the grid anchored at `origin`.

    Voxel (i, j, k) covers [origin + (i, j, k) * voxel, origin + (i+1, j+1, k+1) * voxel).
    Computed in float64 as floor((p - origin) / voxel + FACE_SNAP_VOXELS): Open3D's arithmetic
    plus the face nudge (see `FACE_SNAP_VOXELS`).
    """
    xyz = check_points(xyz, "xyz")
    origin = np.asarray(origin, dtype=np.float64)
    keys = [_axis_index(xyz[:, axis], voxel_size, float(origin[axis])) for axis in range(3)]
    return np.stack(keys, axis=1).astype(np.int64)


def _axis_index(coordinate: np.ndarray, voxel_size: float, origin: float) -> np.ndarray:
    """(N,) float64 voxel index along one axis (integer-valued), with the face nudge.

    Open3D's arithmetic, floor((p - origin) / voxel), done in place in one buffer (allocating a
    temporary per operation was measurably slower on whole frames).
    """
    index = np.subtract(coordinate, origin, dtype=np.float64)
    index /= voxel_size
    index += FACE_SNAP_VOXELS
    return np.floor(index, out=index)


def _check_voxel_args(voxel_size: float, origin: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    if not (np.isfinite(voxel_size) and voxel_size > 0):
        raise PointCloudError(f"voxel_size must be a positive number of metres, got {voxel_size}")
    origin_array = np.asarray(origin, dtype=np.float64)
    if origin_array.shape != (3,):
        raise PointCloudError(f"origin must be (3,), got shape {origin_array.shape}")
    return origin_array


def _voxel_group_ids(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, voxel_size: float, origin: np.ndarray
) -> tuple[np.ndarray, int]:
    """(N,) id of each point's voxel, ids numbered 0..M-1 in sorted voxel-key order; and M.

    One linear key per point (x index major) over the occupied key box, hashed to a group id,
    the groups then numbered in key order. Coordinates are handled as
    separate 1-D arrays: contiguous passes are several times faster than (N, 3) axis reductions.
    """
    index = [_axis_index(c, voxel_size, float(o)) for c, o in zip((x, y, z), origin)]
    lows = [float(i.min()) for i in index]
    dims = [int(i.max() - low) + 1 for i, low in zip(index, lows)]
    # float64 holds these integers exactly (< 2**53), so the key is built without int casts.
    linear = ((index[0] - lows[0]) * dims[1] + (index[1] - lows[1])) * dims[2] + (index[2] - lows[2])
    n_cells = dims[0] * dims[1] * dims[2]
    linear = linear.astype(np.int32 if n_cells <= _INT32_KEY_LIMIT else np.int64)
    # np.unique numbers the distinct keys in sorted order, so the output is key-sorted and
    # independent of the input's point order (whole frames take `voxel_means_of_runs` instead).
    uniques, group = np.unique(linear, return_inverse=True)
    return group.reshape(-1), len(uniques)


def voxel_average_columns(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    features: tuple[np.ndarray, ...],
    voxel_size: float,
    origin: np.ndarray | tuple[float, float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """Core of the voxel grid, on per-coordinate columns (the fast layout for the RGB-D path).

    Args:
        x, y, z: (N,) coordinates, metres (any float dtype; keys and means use float64).
        features: F arrays of shape (N,) (e.g. r, g, b) averaged per voxel like the position.
        voxel_size: voxel edge, metres.
        origin: (3,) grid anchor, metres.

    Returns:
        xyz: (M, 3) float64 mean position per occupied voxel, sorted by voxel key.
        features: (M, F) float64 mean of each feature per voxel, same order.
    """
    origin_array = _check_voxel_args(voxel_size, origin)
    n = len(x)
    if not (len(y) == n and len(z) == n and all(len(f) == n for f in features)):
        raise PointCloudError("x, y, z and every feature column must have the same length")
    if n == 0:
        return np.zeros((0, 3)), np.zeros((0, len(features)))
    group, n_groups = _voxel_group_ids(x, y, z, voxel_size, origin_array)
    counts = np.bincount(group, minlength=n_groups).astype(np.float64)

    def mean(column: np.ndarray) -> np.ndarray:
        return np.bincount(group, weights=column, minlength=n_groups) / counts

    xyz = np.stack([mean(x), mean(y), mean(z)], axis=1)
    averaged = np.stack([mean(f) for f in features], axis=1) if features else np.zeros((n_groups, 0))
    return xyz, averaged


def grid_cells(voxel_size: float, workspace: WorkspaceBox) -> list[int]:
    """Voxels along x, y, z of the workspace grid (the max face included)."""
    return [int(np.floor((hi - lo) / voxel_size + FACE_SNAP_VOXELS)) + 1
            for lo, hi in zip(workspace.min_array, workspace.max_array)]


def voxel_means_of_runs(keys: np.ndarray, sums: np.ndarray, drop_key: int) -> np.ndarray:
    """Merge runs of points that share a voxel into one mean per voxel, in key order.

    A frame's pixels arrive as runs (neighbouring pixels of one row in one voxel, already summed,
    see `pointcloud.canonical_scene_cloud`); a voxel is the union of its runs over several rows.
    The runs are sorted once by key (as one int64 of key and run number, NumPy's fast integer
    sort) and every row of `sums` is totalled per voxel with `np.bincount`.

    Args:
        keys: (R,) int linear voxel key of each run.
        sums: (1 + F, R) float64: the number of points of each run, then its sums of F quantities
            (one contiguous row each).
        drop_key: the key of runs to leave out (the largest key: points outside the crop).

    Returns:
        (M, F) float64 mean of each quantity per voxel, rows in increasing key order.
    """
    n_runs = len(keys)
    if n_runs == 0:
        return np.zeros((0, len(sums) - 1))
    shift = max(1, n_runs.bit_length())
    composite = keys.astype(np.int64)
    composite <<= shift
    composite |= np.arange(n_runs)
    composite.sort()
    order = composite & ((1 << shift) - 1)
    composite >>= shift  # the sorted keys
    first = np.empty(n_runs, dtype=bool)
    first[0] = True
    np.not_equal(composite[1:], composite[:-1], out=first[1:])
    group_sorted = np.cumsum(first, dtype=np.int32)
    group_sorted -= 1
    n_groups = int(group_sorted[-1]) + 1
    voxels = n_groups - 1 if composite[-1] == drop_key else n_groups  # drop_key sorts last
    group = np.empty(n_runs, dtype=np.intp)
    group[order] = group_sorted
    counts = np.bincount(group, sums[0], n_groups)[:voxels]
    means = np.empty((len(sums) - 1, voxels))
    for row, run_sums in enumerate(sums[1:]):
        np.divide(np.bincount(group, run_sums, n_groups)[:voxels], counts, out=means[row])
    return means.T


def voxel_downsample(
    xyz: np.ndarray,
    rgb: np.ndarray,
    voxel_size: float = PAPER_VOXEL_SIZE_M,
    origin: np.ndarray | tuple[float, float, float] = PAPER_WORKSPACE_MIN_M,
) -> tuple[np.ndarray, np.ndarray]:
    """Average points and colours per voxel of the grid anchored at `origin`.

    Args:
        xyz: (N, 3) points, metres (float32 or float64).
        rgb: (N, 3) colours in [0, 1].
        voxel_size: voxel edge, metres (paper: 5 mm).
        origin: (3,) grid anchor, metres; default the paper workspace's min corner. Pass the
            min corner of the workspace you cropped with.

    Returns:
        xyz: (M, 3) float32 mean position per occupied voxel.
        rgb: (M, 3) float32 mean colour per occupied voxel.
        Rows are sorted by voxel key (x index, then y, then z). Means are accumulated in float64.

    Example:
        >>> xyz = np.array([[0.001, 0, 0], [0.003, 0, 0], [0.011, 0, 0]])
        >>> voxel_downsample(xyz, np.ones((3, 3)), 0.01, (0, 0, 0))[0][:, 0]
        array([0.002, 0.011], dtype=float32)
    """
    xyz = check_points(xyz, "xyz")
    rgb = check_points(rgb, "rgb")
    if rgb.shape[0] != xyz.shape[0]:
        raise PointCloudError(f"xyz and rgb must have the same length, got {xyz.shape[0]} and {rgb.shape[0]}")
    means_xyz, means_rgb = voxel_average_columns(
        xyz[:, 0], xyz[:, 1], xyz[:, 2], (rgb[:, 0], rgb[:, 1], rgb[:, 2]), voxel_size, origin
    )
    return means_xyz.astype(np.float32), means_rgb.astype(np.float32)


def voxel_downsample_xyz(
    xyz: np.ndarray,
    voxel_size: float = PAPER_VOXEL_SIZE_M,
    origin: np.ndarray | tuple[float, float, float] = PAPER_WORKSPACE_MIN_M,
) -> np.ndarray:
    """Positions-only `voxel_downsample`: (N, 3) points → (M, 3) float64 mean per voxel, key-sorted.

    Kept in float64 because templates (e.g. the CER) are built from it and transformed later.
    """
    xyz = check_points(xyz, "xyz")
    return voxel_average_columns(xyz[:, 0], xyz[:, 1], xyz[:, 2], (), voxel_size, origin)[0]
