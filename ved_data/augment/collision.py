"""Is any query point within a distance of a reference cloud? A spatial hash, no KD-tree needed.

Why a hash: scipy is not a dependency, and Open3D's KD-tree answers one query point per Python
call (hundreds of calls per sample). With cells of edge `radius`, a reference point within
`radius` of a query point lies in one of the 27 cells around the query's cell, and at a 5 mm
voxelized cloud a 1 cm cell holds only a handful of points, so the exact test touches few pairs.
The reference cloud is first cropped to the query's bounding box grown by `radius` (a vectorized
mask), so only the scene near the CER is hashed.
"""

from __future__ import annotations

import numpy as np

from ved_data.geometry.voxel import check_points

_NEIGHBOUR_OFFSETS = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"), axis=-1).reshape(-1, 3)


def any_within(query: np.ndarray, reference: np.ndarray, radius: float) -> bool:
    """True when some point of `query` (Q, 3) is closer than `radius` (m) to some point of `reference` (M, 3)."""
    query = check_points(query, "query").astype(np.float64, copy=False)
    reference = check_points(reference, "reference")
    if radius <= 0 or len(query) == 0 or len(reference) == 0:
        return False
    lo = query.min(axis=0) - radius
    hi = query.max(axis=0) + radius
    near = reference[np.all((reference >= lo) & (reference <= hi), axis=1)].astype(np.float64)
    if len(near) == 0:
        return False
    origin = lo - radius  # one spare cell below so neighbour indices stay >= 0
    dims = np.floor((hi + radius - origin) / radius).astype(np.int64) + 2
    ref_cells = np.floor((near - origin) / radius).astype(np.int64)
    ref_keys = (ref_cells[:, 0] * dims[1] + ref_cells[:, 1]) * dims[2] + ref_cells[:, 2]
    order = np.argsort(ref_keys, kind="stable")
    ref_keys, near = ref_keys[order], near[order]
    query_cells = np.floor((query - origin) / radius).astype(np.int64)
    cells = (query_cells[:, None, :] + _NEIGHBOUR_OFFSETS[None]).reshape(-1, 3)
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    starts = np.searchsorted(ref_keys, keys, side="left")
    counts = np.searchsorted(ref_keys, keys, side="right") - starts
    total = int(counts.sum())
    if total == 0:
        return False
    owner = np.repeat(np.arange(len(keys)) // len(_NEIGHBOUR_OFFSETS), counts)
    first = np.repeat(starts - (np.cumsum(counts) - counts), counts)
    ref_index = first + np.arange(total)
    gaps = query[owner] - near[ref_index]
    return bool(np.any(np.einsum("ij,ij->i", gaps, gaps) < radius * radius))
