"""Which points lie within a distance of another cloud? A spatial hash, no KD-tree needed.

Why a hash: scipy is not a dependency, and Open3D's KD-tree answers one query point per Python
call (hundreds of calls per sample). With cells of edge `radius`, a point within `radius` of
another lies in one of the 27 cells around the other's cell, so hashing one cloud (sorted cell
keys) and probing it with the 27 neighbour cells of each point of the other finds every pair
within `radius` with a handful of distance tests. The reference cloud is first cropped to the
query's bounding box grown by `radius` (a vectorized mask): near the CER only tens to hundreds of
scene points remain, so those are the probes, and the CER points are the hashed side.
"""

from __future__ import annotations

import numpy as np

from ved_data.geometry.voxel import check_points

_NEIGHBOUR_OFFSETS = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"), axis=-1).reshape(-1, 3)


def crop_to_box(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The rows of `points` (M, 3) inside the axis-aligned box [lo, hi] (3,) (bounds included)."""
    points = check_points(points, "points")
    lo, hi = np.asarray(lo, dtype=points.dtype), np.asarray(hi, dtype=points.dtype)
    inside = (points[:, 0] >= lo[0]) & (points[:, 0] <= hi[0])
    for axis in (1, 2):
        inside &= (points[:, axis] >= lo[axis]) & (points[:, axis] <= hi[axis])
    return points[inside]


def close_pairs(hashed: np.ndarray, probes: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i into `hashed` (A, 3), j into `probes` (B, 3)) of points closer than `radius` (m)."""
    hashed = check_points(hashed, "hashed").astype(np.float64, copy=False)
    probes = check_points(probes, "probes").astype(np.float64, copy=False)
    empty = np.zeros(0, dtype=np.int64)
    if radius <= 0 or len(hashed) == 0 or len(probes) == 0:
        return empty, empty
    origin = np.minimum(hashed.min(axis=0), probes.min(axis=0)) - 2 * radius  # neighbour indices stay >= 0
    top = np.maximum(hashed.max(axis=0), probes.max(axis=0)) + 2 * radius
    dims = np.floor((top - origin) / radius).astype(np.int64) + 2
    cells = np.floor((hashed - origin) / radius).astype(np.int64)
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    order = np.argsort(keys)  # any order among equal keys will do
    keys = keys[order]
    probe_cells = (np.floor((probes - origin) / radius).astype(np.int64)[:, None, :] + _NEIGHBOUR_OFFSETS[None]).reshape(-1, 3)
    probe_keys = (probe_cells[:, 0] * dims[1] + probe_cells[:, 1]) * dims[2] + probe_cells[:, 2]
    starts = np.searchsorted(keys, probe_keys, side="left")
    counts = np.searchsorted(keys, probe_keys, side="right") - starts
    total = int(counts.sum())
    if total == 0:
        return empty, empty
    probe_index = np.repeat(np.arange(len(probe_keys)) // len(_NEIGHBOUR_OFFSETS), counts)
    sorted_index = np.repeat(starts - (np.cumsum(counts) - counts), counts) + np.arange(total)
    hashed_index = order[sorted_index]
    gaps = hashed[hashed_index] - probes[probe_index]
    close = np.einsum("ij,ij->i", gaps, gaps) < radius * radius
    return hashed_index[close], probe_index[close]


def any_within(query: np.ndarray, reference: np.ndarray, radius: float) -> bool:
    """True when some point of `query` (Q, 3) is closer than `radius` (m) to some point of `reference` (M, 3)."""
    query = check_points(query, "query")
    if radius <= 0 or len(query) == 0 or len(reference) == 0:
        return False
    near = crop_to_box(reference, query.min(axis=0) - radius, query.max(axis=0) + radius)
    return len(close_pairs(query, near, radius)[0]) > 0


def within_mask(points: np.ndarray, reference: np.ndarray, radius: float) -> np.ndarray:
    """(M,) bool: which of `points` (M, 3) are closer than `radius` (m) to some point of `reference` (Q, 3)."""
    points = check_points(points, "points")
    mask = np.zeros(len(points), dtype=bool)
    if radius <= 0 or len(points) == 0 or len(reference) == 0:
        return mask
    reference = check_points(reference, "reference")
    lo, hi = reference.min(axis=0) - radius, reference.max(axis=0) + radius
    candidates = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
    _, probe = close_pairs(reference, points[candidates], radius)
    mask[candidates[probe]] = True
    return mask
