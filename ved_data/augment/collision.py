"""Which points lie within a distance of another cloud? scipy's k-d tree, on a cropped reference.

Why a crop first: near the CER only tens to hundreds of the scene's points matter, so the
reference cloud is cut to the query's bounding box grown by `radius` (one vectorized mask) before
scipy's `cKDTree` answers the nearest-neighbour questions for all query points in one call.
Distances are compared strictly (`< radius`), as the augmentation's clearance rule says.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ved_data.geometry.voxel import check_points


def crop_to_box(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The rows of `points` (M, 3) inside the axis-aligned box [lo, hi] (3,) (bounds included)."""
    points = check_points(points, "points")
    lo, hi = np.asarray(lo, dtype=points.dtype), np.asarray(hi, dtype=points.dtype)
    inside = (points[:, 0] >= lo[0]) & (points[:, 0] <= hi[0])
    for axis in (1, 2):
        inside &= (points[:, axis] >= lo[axis]) & (points[:, axis] <= hi[axis])
    return points[inside]


def _nearest_distance(points: np.ndarray, reference: np.ndarray, radius: float) -> np.ndarray:
    """(M,) distance from each of `points` to its nearest `reference` point (inf beyond `radius`)."""
    tree = cKDTree(np.asarray(reference, dtype=np.float64))
    distance, _ = tree.query(np.asarray(points, dtype=np.float64), k=1, distance_upper_bound=radius)
    return distance


def any_within(query: np.ndarray, reference: np.ndarray, radius: float) -> bool:
    """True when some point of `query` (Q, 3) is closer than `radius` (m) to some point of `reference` (M, 3)."""
    query = check_points(query, "query")
    if radius <= 0 or len(query) == 0 or len(reference) == 0:
        return False
    near = crop_to_box(reference, query.min(axis=0) - radius, query.max(axis=0) + radius)
    if len(near) == 0:
        return False
    return bool((_nearest_distance(near, query, radius) < radius).any())


def within_mask(points: np.ndarray, reference: np.ndarray, radius: float) -> np.ndarray:
    """(M,) bool: which of `points` (M, 3) are closer than `radius` (m) to some point of `reference` (Q, 3)."""
    points = check_points(points, "points")
    mask = np.zeros(len(points), dtype=bool)
    if radius <= 0 or len(points) == 0 or len(reference) == 0:
        return mask
    reference = check_points(reference, "reference")
    lo, hi = reference.min(axis=0) - radius, reference.max(axis=0) + radius
    candidates = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1))
    if len(candidates):
        mask[candidates] = _nearest_distance(points[candidates], reference, radius) < radius
    return mask
