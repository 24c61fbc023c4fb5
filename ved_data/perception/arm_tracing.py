"""Follow the forearm (and upper arm) from the wrist through the depth-connected region.

Why: the hand's own landmarks say little about where the forearm goes. A cone along the hand's
axis (wrist minus middle knuckle) misses the arm whenever the wrist is flexed or turned — on a
real D400 sequence it masked a quarter of the forearm's pixels. The arm is, however, a tube of
nearly constant radius that bends slowly, so it can be *traced*: starting at the wrist, take the
points of the depth-connected region in a short slab ahead, within the arm's radius of the
current axis, move the axis to their centroid and turn it toward them (by a bounded angle), and
repeat until the slab is empty (the arm left the image, or ended at the body).

Everything is vectorized over the region's points; the loop runs over slabs (a few dozen at most),
and each slab looks only at the centroids a k-d tree (scipy's ``cKDTree``) returns within the
slab's bounding sphere, so a frame whose connected region holds a whole person and a table costs
what the arm costs.
"""

from __future__ import annotations

from dataclasses import dataclass

import logging
import math

import numpy as np
from scipy.spatial import cKDTree

from ved_data.errors import VedError

logger = logging.getLogger(__name__)

#: `voxel_centroids` counts on the cell grid (instead of sorting the points' keys) while the grid
#: holds at most this many cells per point: counting costs the grid's size, sorting N log N.
GRID_CELLS_PER_POINT = 4


@dataclass(frozen=True)
class ArmTraceConfig:
    """Geometry of the traced arm (metres, degrees)."""

    radius_m: float = 0.045
    """Largest distance of an arm point from the traced axis (forearm radius ~3-4 cm + axis error)."""
    radius_growth: float = 0.1
    """Growth of that radius per metre along the arm (the upper arm is thicker than the wrist)."""
    slab_m: float = 0.04
    """Length of one tracing step along the axis."""
    start_behind_m: float = 0.01
    """The first slab starts this far in front of the wrist (the wrist crease belongs to both)."""
    max_length_m: float = 0.9
    """Longest traced arm (hand to shoulder); stops a trace that wandered into the scene."""
    max_turn_deg: float = 30.0
    """Largest change of the axis direction per slab (an elbow bends over several slabs)."""
    min_slab_points: int = 30
    """A slab with fewer points ends the trace (noise, a few flying pixels)."""
    start_ring_m: tuple[float, float] = (0.03, 0.10)
    """The arm's first direction is measured on the connected points this far from the wrist."""
    max_start_angle_deg: float = 80.0
    """...that lie within this angle of the hand's own axis (wrist minus middle knuckle)."""
    core_fraction: float = 0.5
    """Points within this fraction of the radius from the axis form the arm's core (its colour sample)."""
    max_fill: float = 0.85
    """A slab whose points reach out to this fraction of the radius (90th percentile) has left
    the arm for a wide surface (the torso, a table): the trace ends there. On real SR305 frames
    arm slabs reached 0.45-0.85 of it, the slab that entered the body 0.93."""
    voxel_m: float = 0.01
    """The trace runs on voxel centroids of this size (a 720p frame has ~10^6 connected points;
    the arm's geometry is centimetres), and every point takes its voxel's verdict."""
    fill_check_after_m: float = 0.1
    """...but only this far from the wrist: the first slabs hold the wrist and the heel of the hand."""

    def __post_init__(self) -> None:
        if self.radius_m <= 0 or self.slab_m <= 0 or self.max_length_m <= 0:
            raise VedError(f"ArmTraceConfig: radius, slab and length must be > 0, got {self}")


def _weighted_percentile(values: np.ndarray, weights: np.ndarray, fraction: float) -> float:
    order = np.argsort(values)
    cumulative = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(cumulative, fraction * cumulative[-1])])


def _rotate_toward(current: np.ndarray, target: np.ndarray, max_turn_rad: float) -> np.ndarray:
    """Unit vector from ``current`` toward ``target`` turned by at most ``max_turn_rad``."""
    target = target / max(np.linalg.norm(target), 1e-12)
    cos_angle = float(np.clip(current @ target, -1.0, 1.0))
    angle = np.arccos(cos_angle)
    if angle <= max_turn_rad:
        return target
    orthogonal = target - cos_angle * current
    norm = np.linalg.norm(orthogonal)
    if norm < 1e-9:
        return current
    orthogonal /= norm
    return np.cos(max_turn_rad) * current + np.sin(max_turn_rad) * orthogonal


def initial_direction(points: np.ndarray, wrist: np.ndarray, hand_axis: np.ndarray,
                      config: ArmTraceConfig, weights: np.ndarray | None = None) -> np.ndarray:
    """Where the arm leaves the wrist, measured on the points around it.

    The hand's axis (wrist minus middle knuckle) is a poor guide once the wrist flexes, and its
    depth component is the least certain; the connected points 3-10 cm from the wrist within
    80 degrees of it are the forearm's first few centimetres (the table and the held object are
    either not that close in 3D or lie ahead of the hand). Falls back to the hand's axis."""
    rel = points - wrist
    distance = np.linalg.norm(rel, axis=1)
    low, high = config.start_ring_m
    in_ring = (distance >= low) & (distance <= high)
    cos_limit = np.cos(np.deg2rad(config.max_start_angle_deg))
    ahead = in_ring & (rel @ hand_axis >= cos_limit * distance)
    weights = np.ones(points.shape[0]) if weights is None else weights
    if weights[ahead].sum() < config.min_slab_points:
        return hand_axis
    direction = np.average(rel[ahead], axis=0, weights=weights[ahead])
    norm = np.linalg.norm(direction)
    return direction / norm if norm > 1e-9 else hand_axis


def trace_arm(points: np.ndarray, wrist: np.ndarray, axis: np.ndarray,
              config: ArmTraceConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which of ``points`` belong to the arm that leaves the hand at ``wrist`` along ``axis``.

    Args:
        points: ``(N, 3)`` camera-frame points of the region depth-connected to the hand.
        wrist: ``(3,)`` wrist position.
        axis: ``(3,)`` initial direction from the wrist up the forearm (need not be unit).
        config: tube geometry.

    Returns:
        ``(N,)`` bool, True for points inside the traced tube, and ``(N,)`` bool for its core
        (within ``core_fraction`` of the radius from the axis: the arm beyond doubt).
    """
    config = config or ArmTraceConfig()
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise VedError(f"trace_arm: points must be (N, 3), got {points.shape}")
    direction = np.asarray(axis, dtype=np.float64)
    norm = np.linalg.norm(direction)
    if norm < 1e-9 or not np.all(np.isfinite(wrist)) or points.shape[0] == 0:
        return np.zeros(points.shape[0], dtype=bool), np.zeros(points.shape[0], dtype=bool)
    centroids, weights, voxel_of_point = voxel_centroids(points, config.voxel_m)
    arm, core = _trace_on_centroids(centroids, weights, np.asarray(wrist, dtype=np.float64), direction / norm, config)
    return arm[voxel_of_point], core[voxel_of_point]


def voxel_centroids(points: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(V, 3)`` centroids and ``(V,)`` point counts of the occupied voxels, and ``(N,)`` each point's voxel.

    Voxels are numbered in the order of their (z, y, x) cell. When the region's cell grid is small
    next to the number of points (a frame's connected region: ~10^5-10^6 points in ~10^5 cells), the
    voxels are counted on the grid (one `np.bincount`) instead of sorting every point's key; both give
    the same numbering, centroids and counts."""
    cells = points - points.min(axis=0)
    cells /= voxel_m
    np.floor(cells, out=cells)
    cells = cells.astype(np.int64)
    extent = cells.max(axis=0) + 1 if len(cells) else np.ones(3, dtype=np.int64)
    grid_cells = int(np.prod(extent))
    if grid_cells <= GRID_CELLS_PER_POINT * len(cells):
        keys = (cells[:, 2] * extent[1] + cells[:, 1]) * extent[0] + cells[:, 0]
        grid_counts = np.bincount(keys, minlength=grid_cells)
        occupied = grid_counts > 0
        voxel_of_cell = np.cumsum(occupied) - 1
        voxel_of_point = voxel_of_cell[keys]
        counts = grid_counts[occupied]
    else:
        keys = cells[:, 0] | (cells[:, 1] << 21) | (cells[:, 2] << 42)
        _, voxel_of_point, counts = np.unique(keys, return_inverse=True, return_counts=True)
    sums = np.stack([np.bincount(voxel_of_point, weights=points[:, k], minlength=counts.size) for k in range(3)], axis=1)
    return sums / counts[:, None], counts.astype(np.float64), voxel_of_point


def _trace_on_centroids(points: np.ndarray, weights: np.ndarray, wrist: np.ndarray, direction: np.ndarray,
                        config: ArmTraceConfig) -> tuple[np.ndarray, np.ndarray]:
    """The slab loop of :func:`trace_arm` on weighted points (voxel centroids)."""
    direction = initial_direction(points, wrist, direction, config, weights)
    centre = np.asarray(wrist, dtype=np.float64) - config.start_behind_m * direction
    arm = np.zeros(points.shape[0], dtype=bool)
    core = np.zeros(points.shape[0], dtype=bool)
    tree = cKDTree(points)
    travelled = 0.0
    max_turn = np.deg2rad(config.max_turn_deg)
    while travelled < config.max_length_m:
        radius = config.radius_m + config.radius_growth * travelled
        # Every slab point lies within hypot(slab, radius) of the slab's start: those are the candidates.
        # Sorted, so that sums and averages run in the same order as over the whole array.
        candidates = np.sort(np.asarray(tree.query_ball_point(centre, math.hypot(config.slab_m, radius)), dtype=np.int64))
        rel = points[candidates] - centre
        along = rel @ direction
        lateral = np.linalg.norm(rel - along[:, None] * direction, axis=1)
        inside = (along >= 0.0) & (along <= config.slab_m) & (lateral <= radius)
        slab = candidates[inside]
        along, lateral = along[inside], lateral[inside]
        count = int(weights[slab].sum())
        if count < config.min_slab_points:
            break
        fill = _weighted_percentile(lateral, weights[slab], 0.9) / radius
        logger.debug("arm slab at %.2f m: %d points, filled to %.2f of the radius", travelled, count, fill)
        if fill > config.max_fill and travelled >= config.fill_check_after_m:
            break
        arm[slab] = True
        core[slab[lateral <= config.core_fraction * radius]] = True
        # The slab's far half says where the arm goes next; the near half is shared with the last slab.
        far = slab[along >= 0.5 * config.slab_m]
        use = far if weights[far].sum() >= config.min_slab_points // 2 else slab
        target = np.average(points[use], axis=0, weights=weights[use])
        direction = _rotate_toward(direction, target - centre, max_turn)
        # Next slab starts half a slab on, re-centred on the arm (the centroid lies on its visible skin).
        new_centre = target - 0.25 * config.slab_m * direction
        advance = float((new_centre - centre) @ direction)
        if advance < 0.25 * config.slab_m:
            new_centre = new_centre + (0.25 * config.slab_m - advance) * direction
            advance = 0.25 * config.slab_m
        centre = new_centre
        travelled += advance
    return arm, core
