"""Embodiment masks: the pixels of the human hand and forearm, to be removed from the point cloud.

Why: embodiment canonicalization deletes the hand's own points before the canonical gripper is
drawn in; points left on the hand teach the policy human morphology, points taken off a grasped
object delete task geometry. The paper used SAM2; with no such weights here the default is a
depth method that needs only the landmarks we already have:

1. **Where the hand may be (3D bound).** A pixel is *allowed* when its back-projected point lies
   within ``finger_bound_m`` of a finger bone or ``palm_bound_m`` of a palm bone of the 3D hand
   skeleton, or inside a forearm cone that starts at the wrist and runs away from the fingers
   (wrist minus middle-MCP direction) for ``forearm_length_m`` (``None``: to the image border).
   A grasped object touches the fingers but lies *ahead* of them, so the bound stops the fill
   from swallowing it (or the table under it).
2. **What is connected to it (depth continuity).** ``cv2.floodFill`` on the float depth image,
   4-connected, neighbour steps below ``depth_step_m``, from seeds at the landmark pixels whose
   depth agrees with the 3D landmark, never entering disallowed pixels. A body or wall behind
   the hand is separated by its depth jump, not by the bound. (A first, unbounded fill finds the
   pixels reachable at all, so the 3D bound is only evaluated on those.)
3. **Margin.** The region is dilated with a ``dilation_px`` x ``dilation_px`` square kernel
   (:data:`MASK_DILATION_PX` = 10, the paper's "kernel size of 10"), which also covers the
   flying pixels and holes on the silhouette.

When the 3D landmarks are missing but 2D ones exist, the mask falls back to the dilated convex
hull of the 2D landmarks (``MaskInfo.method == 'landmark_hull'``; no forearm).

Storage (:func:`encode_masks` / :func:`decode_masks`): a ``(T, H, W)`` bool stack is bit-packed
row-major with ``np.packbits`` and compressed with ``zlib`` (level 6) behind a 16-byte header
(magic ``VEDM``, format version, T, H, W as little-endian uint32). Masks are large uniform
regions, so this is typically 100-400x smaller than the raw bools and needs no image codec.
"""

from __future__ import annotations

import logging
import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from ved_data.errors import VedError
from ved_data.perception.landmarks import NUM_LANDMARKS
from ved_data.perception.lifting import check_intrinsics

logger = logging.getLogger(__name__)

#: The paper's dilation kernel size (pixels) applied to every embodiment mask.
MASK_DILATION_PX = 10
#: Parent of each landmark in the hand's kinematic tree (the wrist has none).
LANDMARK_PARENT = (-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19)
#: Bones across the palm (in addition to the tree), so the palm's interior is inside the bound.
PALM_CROSS_BONES = ((5, 9), (9, 13), (13, 17), (1, 5))
#: Landmarks whose bone to their parent belongs to the palm (wrist-to-MCP, thumb CMC).
PALM_CHILDREN = frozenset({1, 2, 5, 9, 13, 17})
MIDDLE_MCP = 9
WRIST = 0
_ENCODING_MAGIC = b"VEDM"
_ENCODING_VERSION = 1
_HEADER = struct.Struct("<4sIIII")


@dataclass
class MaskConfig:
    """Settings of the depth-region embodiment mask (metres and pixels)."""

    dilation_px: int = MASK_DILATION_PX
    """Side of the square dilation kernel (0 = no dilation)."""
    depth_step_m: float = 0.02
    """Largest depth step between 4-neighbours inside one surface."""
    finger_bound_m: float = 0.02
    """Largest distance of a hand point from a finger bone (finger radius + landmark error)."""
    palm_bound_m: float = 0.03
    """Largest distance of a hand point from a palm bone."""
    forearm_radius_m: float = 0.05
    """Forearm cone radius at the wrist."""
    forearm_flare: float = 0.35
    """Growth of the cone radius per metre along the forearm (absorbs wrist flexion)."""
    forearm_length_m: float | None = None
    """How far the cone runs from the wrist; ``None`` follows it to the image border."""
    seed_tolerance_m: float = 0.04
    """A landmark pixel seeds the fill only if its depth is within this of the 3D landmark's z."""
    seed_search_radius_px: int = 2
    min_depth_m: float = 0.1
    max_depth_m: float = 5.0

    def __post_init__(self) -> None:
        if self.dilation_px < 0 or self.depth_step_m <= 0:
            raise VedError(f"MaskConfig: dilation_px >= 0 and depth_step_m > 0 needed, got "
                           f"{self.dilation_px}, {self.depth_step_m}")


@dataclass
class MaskInfo:
    """What :func:`embodiment_mask` did: ``method`` is ``depth_region``, ``landmark_hull`` or ``empty``."""

    method: str
    num_seeds: int
    region_px: int
    """Pixels reached by the fill, before dilation."""
    mask_px: int
    """Pixels in the final (dilated) mask."""
    forearm_axis_cam: np.ndarray | None
    """``(3,)`` unit direction from the wrist along the forearm, or None."""


def _check_inputs(depth_m: np.ndarray, landmarks_px: np.ndarray, landmarks_cam: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    depth_m = np.asarray(depth_m)
    landmarks_px = np.asarray(landmarks_px, dtype=np.float64)
    landmarks_cam = np.asarray(landmarks_cam, dtype=np.float64)
    if depth_m.ndim != 2 or not np.issubdtype(depth_m.dtype, np.floating):
        raise VedError(f"depth must be a float (H, W) image in metres, got {depth_m.dtype} {depth_m.shape}")
    if landmarks_px.shape != (NUM_LANDMARKS, 2) or landmarks_cam.shape != (NUM_LANDMARKS, 3):
        raise VedError(f"landmarks_px must be (21, 2) and landmarks_cam (21, 3), got "
                       f"{landmarks_px.shape} and {landmarks_cam.shape}")
    return depth_m.astype(np.float32), landmarks_px, landmarks_cam


def skeleton_segments(landmarks_cam: np.ndarray, finger_bound_m: float, palm_bound_m: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bones of the 3D hand skeleton with their distance bounds.

    A landmark whose parent is missing is joined to its nearest present ancestor; a present
    landmark with no present ancestor becomes a zero-length bone (a sphere).

    Returns:
        starts ``(B, 3)``, ends ``(B, 3)`` and bounds ``(B,)`` (metres).
    """
    present = np.all(np.isfinite(landmarks_cam), axis=1)
    starts, ends, bounds = [], [], []
    for child in range(NUM_LANDMARKS):           # 21 fixed landmarks: a loop over the model, not data
        if not present[child]:
            continue
        parent = LANDMARK_PARENT[child]
        while parent >= 0 and not present[parent]:
            parent = LANDMARK_PARENT[parent]
        starts.append(landmarks_cam[parent] if parent >= 0 else landmarks_cam[child])
        ends.append(landmarks_cam[child])
        bounds.append(palm_bound_m if child in PALM_CHILDREN or child == WRIST else finger_bound_m)
    for a, b in PALM_CROSS_BONES:
        if present[a] and present[b]:
            starts.append(landmarks_cam[a])
            ends.append(landmarks_cam[b])
            bounds.append(palm_bound_m)
    if not starts:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    return np.asarray(starts), np.asarray(ends), np.asarray(bounds)


def points_near_segments(points: np.ndarray, starts: np.ndarray, ends: np.ndarray,
                         bounds: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: point within ``bounds[b]`` of segment ``b`` for some ``b``.

    Args:
        points: ``(N, 3)``; starts, ends: ``(B, 3)``; bounds: ``(B,)``.
    """
    if points.ndim != 2 or points.shape[1] != 3 or starts.shape != ends.shape or starts.shape[0] != bounds.shape[0]:
        raise VedError(f"points_near_segments: bad shapes {points.shape}, {starts.shape}, {ends.shape}, {bounds.shape}")
    near = np.zeros(points.shape[0], dtype=bool)
    if starts.shape[0] == 0 or points.shape[0] == 0:
        return near
    axis = ends - starts                                                  # (B, 3)
    length_sq = np.maximum(np.sum(axis ** 2, axis=1), 1e-12)
    for chunk in range(0, points.shape[0], 65536):                        # bounded memory
        p = points[chunk:chunk + 65536]
        rel = p[:, None, :] - starts[None]                                # (n, B, 3)
        s = np.clip(np.einsum("nbk,bk->nb", rel, axis) / length_sq, 0.0, 1.0)
        dist_sq = np.sum((rel - s[..., None] * axis[None]) ** 2, axis=-1)
        near[chunk:chunk + 65536] = np.any(dist_sq <= bounds[None] ** 2, axis=1)
    return near


def forearm_axis(landmarks_cam: np.ndarray) -> np.ndarray | None:
    """``(3,)`` unit vector wrist - middle MCP (pointing up the forearm), or None if unknown."""
    wrist, mcp = landmarks_cam[WRIST], landmarks_cam[MIDDLE_MCP]
    if not (np.all(np.isfinite(wrist)) and np.all(np.isfinite(mcp))):
        return None
    direction = wrist - mcp
    norm = np.linalg.norm(direction)
    return direction / norm if norm > 1e-6 else None


def points_in_forearm_cone(points: np.ndarray, wrist: np.ndarray, axis: np.ndarray,
                           config: MaskConfig) -> np.ndarray:
    """``(N,)`` bool: inside the cone from ``wrist`` along ``axis`` (radius grows with ``forearm_flare``)."""
    if points.ndim != 2 or points.shape[1] != 3:
        raise VedError(f"points must be (N, 3), got {points.shape}")
    rel = points - wrist
    along = rel @ axis
    radial = np.linalg.norm(rel - along[:, None] * axis[None], axis=1)
    inside = (along >= 0.0) & (radial <= config.forearm_radius_m + config.forearm_flare * along)
    if config.forearm_length_m is not None:
        inside &= along <= config.forearm_length_m
    return inside


def _allowed_pixels(depth: np.ndarray, valid: np.ndarray, landmarks_cam: np.ndarray, K: np.ndarray,
                    config: MaskConfig) -> tuple[np.ndarray, np.ndarray | None]:
    """``(H, W)`` bool map of pixels whose 3D point lies inside the hand/forearm bound."""
    rows, cols = np.nonzero(valid)
    z = depth[rows, cols].astype(np.float64)
    fx, fy, cx, cy = K
    points = np.stack([(cols - cx) / fx * z, (rows - cy) / fy * z, z], axis=1)
    starts, ends, bounds = skeleton_segments(landmarks_cam, config.finger_bound_m, config.palm_bound_m)
    allowed = np.zeros(points.shape[0], dtype=bool)
    if starts.shape[0]:
        reach = bounds.max()
        low = np.minimum(starts, ends).min(axis=0) - reach
        high = np.maximum(starts, ends).max(axis=0) + reach
        in_box = np.all((points >= low) & (points <= high), axis=1)
        allowed[in_box] = points_near_segments(points[in_box], starts, ends, bounds)
    axis = forearm_axis(landmarks_cam)
    if axis is not None:
        allowed |= points_in_forearm_cone(points, landmarks_cam[WRIST], axis, config)
    allowed_map = np.zeros(depth.shape, dtype=bool)
    allowed_map[rows, cols] = allowed
    return allowed_map, axis


def _seed_pixels(depth: np.ndarray, allowed: np.ndarray, landmarks_px: np.ndarray,
                 landmarks_cam: np.ndarray, config: MaskConfig) -> np.ndarray:
    """``(S, 2)`` int (x, y) seeds: per landmark, the allowed window pixel whose depth best matches it."""
    height, width = depth.shape
    present = np.all(np.isfinite(landmarks_px), axis=1) & np.all(np.isfinite(landmarks_cam), axis=1)
    if not present.any():
        return np.zeros((0, 2), dtype=np.int64)
    centre = np.round(landmarks_px[present]).astype(np.int64)
    offsets = np.arange(-config.seed_search_radius_px, config.seed_search_radius_px + 1)
    cols = (centre[:, 0, None, None] + offsets[None, None, :]).repeat(offsets.size, axis=1)
    rows = (centre[:, 1, None, None] + offsets[None, :, None]).repeat(offsets.size, axis=2)
    cols, rows = cols.reshape(len(centre), -1), rows.reshape(len(centre), -1)
    inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
    cols_c, rows_c = np.clip(cols, 0, width - 1), np.clip(rows, 0, height - 1)
    mismatch = np.abs(depth[rows_c, cols_c] - landmarks_cam[present, 2][:, None])
    usable = inside & allowed[rows_c, cols_c] & (mismatch < config.seed_tolerance_m)
    mismatch = np.where(usable, mismatch, np.inf)
    best = np.argmin(mismatch, axis=1)
    ok = usable[np.arange(len(centre)), best]
    pick = np.arange(len(centre))[ok]
    return np.stack([cols_c[pick, best[ok]], rows_c[pick, best[ok]]], axis=1)


def _flood(depth: np.ndarray, passable: np.ndarray, seeds: np.ndarray, step_m: float) -> np.ndarray:
    """``(H, W)`` bool: pixels reached from ``seeds`` over 4-neighbour depth steps below ``step_m``
    without leaving ``passable`` (``cv2.floodFill`` on the float depth, mask-only)."""
    fill_mask = np.ones((depth.shape[0] + 2, depth.shape[1] + 2), dtype=np.uint8)
    fill_mask[1:-1, 1:-1] = (~passable).astype(np.uint8)      # non-zero = barrier for floodFill
    flags = 4 | cv2.FLOODFILL_MASK_ONLY | (255 << 8)
    for x, y in seeds:                                         # a few seeds; each fill runs in C
        if fill_mask[y + 1, x + 1] == 0:
            cv2.floodFill(depth, fill_mask, (int(x), int(y)), 0, float(step_m), float(step_m), flags)
    return fill_mask[1:-1, 1:-1] == 255


def _dilate(mask: np.ndarray, size: int) -> np.ndarray:
    if size <= 1:
        return mask
    return cv2.dilate(mask.astype(np.uint8), np.ones((size, size), dtype=np.uint8)).astype(bool)


def _landmark_hull_mask(shape: tuple[int, int], landmarks_px: np.ndarray, config: MaskConfig) -> np.ndarray:
    finite = landmarks_px[np.all(np.isfinite(landmarks_px), axis=1)]
    mask = np.zeros(shape, dtype=np.uint8)
    if finite.shape[0] >= 3:
        hull = cv2.convexHull(np.round(finite).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 1)
    elif finite.shape[0]:
        mask[np.clip(np.round(finite[:, 1]).astype(int), 0, shape[0] - 1),
             np.clip(np.round(finite[:, 0]).astype(int), 0, shape[1] - 1)] = 1
    return _dilate(mask.astype(bool), config.dilation_px)


def embodiment_mask(depth_m: np.ndarray, landmarks_px: np.ndarray, landmarks_cam: np.ndarray,
                    K: Iterable[float], config: MaskConfig | None = None,
                    color: np.ndarray | None = None) -> tuple[np.ndarray, MaskInfo]:
    """Mask of the hand and forearm in one frame.

    Args:
        depth_m: ``(H, W)`` float depth in metres (0 = hole), registered to the landmarks' image.
        landmarks_px: ``(21, 2)`` pixel landmarks (NaN rows = unknown).
        landmarks_cam: ``(21, 3)`` camera-frame 3D landmarks (e.g. ``LiftResult.landmarks_cam``).
        K: intrinsics ``(fx, fy, cx, cy)``.
        config: bounds, continuity and dilation settings.
        color: ``(H, W, 3)`` RGB, accepted for colour-aware backends; the depth method ignores it.

    Returns:
        ``(H, W)`` bool mask and a :class:`MaskInfo`.
    """
    config = config or MaskConfig()
    depth, landmarks_px, landmarks_cam = _check_inputs(depth_m, landmarks_px, landmarks_cam)
    k = check_intrinsics(K)
    if color is not None and np.asarray(color).shape[:2] != depth.shape:
        raise VedError(f"color {np.asarray(color).shape} does not match depth {depth.shape}")
    has_3d = np.all(np.isfinite(landmarks_cam), axis=1).any()
    if not has_3d:
        if np.all(np.isfinite(landmarks_px), axis=1).any():
            mask = _landmark_hull_mask(depth.shape, landmarks_px, config)
            return mask, MaskInfo("landmark_hull", 0, 0, int(mask.sum()), None)
        return np.zeros(depth.shape, dtype=bool), MaskInfo("empty", 0, 0, 0, None)

    valid = (depth > config.min_depth_m) & (depth < config.max_depth_m)
    # Pass 1, unbounded: which pixels are depth-connected to any seed at all. Only those can be
    # reached, so the (costlier) 3D bound is evaluated on them alone.
    coarse_seeds = _seed_pixels(depth, valid, landmarks_px, landmarks_cam, config)
    if coarse_seeds.shape[0] == 0:
        mask = _landmark_hull_mask(depth.shape, landmarks_px, config)
        logger.debug("mask: no landmark pixel had consistent depth; falling back to the landmark hull")
        return mask, MaskInfo("landmark_hull", 0, 0, int(mask.sum()), forearm_axis(landmarks_cam))
    reachable = _flood(depth, valid, coarse_seeds, config.depth_step_m)
    # Pass 2, bounded: the same fill, barred from pixels outside the hand/forearm bound.
    allowed, axis = _allowed_pixels(depth, reachable, landmarks_cam, k, config)
    seeds = _seed_pixels(depth, allowed, landmarks_px, landmarks_cam, config)
    if seeds.shape[0] == 0:
        mask = _landmark_hull_mask(depth.shape, landmarks_px, config)
        return mask, MaskInfo("landmark_hull", 0, 0, int(mask.sum()), axis)
    region = _flood(depth, allowed, seeds, config.depth_step_m)
    mask = _dilate(region, config.dilation_px)
    info = MaskInfo("depth_region", int(seeds.shape[0]), int(region.sum()), int(mask.sum()), axis)
    return mask, info


# --------------------------------------------------------------------------- storage


def encode_masks(masks: np.ndarray) -> bytes:
    """``(T, H, W)`` bool masks -> bytes (header + zlib of ``np.packbits``; see module docstring)."""
    masks = np.asarray(masks)
    if masks.ndim != 3 or masks.dtype != np.bool_:
        raise VedError(f"encode_masks: expected a (T, H, W) bool array, got {masks.dtype} {masks.shape}")
    t, h, w = masks.shape
    header = _HEADER.pack(_ENCODING_MAGIC, _ENCODING_VERSION, t, h, w)
    return header + zlib.compress(np.packbits(masks, axis=None).tobytes(), 6)


def decode_masks(data: bytes) -> np.ndarray:
    """Inverse of :func:`encode_masks`: bytes -> ``(T, H, W)`` bool."""
    if len(data) < _HEADER.size:
        raise VedError(f"decode_masks: {len(data)} bytes is shorter than the {_HEADER.size}-byte header")
    magic, version, t, h, w = _HEADER.unpack_from(data)
    if magic != _ENCODING_MAGIC or version != _ENCODING_VERSION:
        raise VedError(f"decode_masks: not a ved-data mask stream (magic {magic!r}, version {version})")
    try:
        packed = np.frombuffer(zlib.decompress(data[_HEADER.size:]), dtype=np.uint8)
    except zlib.error as exc:
        raise VedError(f"decode_masks: corrupt mask stream ({exc})") from exc
    count = t * h * w
    if packed.size != (count + 7) // 8:
        raise VedError(f"decode_masks: {packed.size} packed bytes, expected {(count + 7) // 8} for {t}x{h}x{w}")
    return np.unpackbits(packed, count=count).astype(bool).reshape(t, h, w)
