"""Embodiment masks: the pixels of the human hand and forearm, to be removed from the point cloud.

Why: embodiment canonicalization deletes the hand's own points before the canonical gripper is
drawn in; points left on the arm teach the policy human morphology, points taken off a grasped
object delete task geometry (the worse failure). The paper used SAM2; with no such weights here
the default is a depth-and-colour method that needs only the landmarks we already have. On real
sensor captures the earlier, purely geometric version missed forearms (a cone along the hand's
axis does not follow a flexed wrist) and cut into held objects (a 2 cm bound around the finger
bones reaches the object's face); each step below answers one of those failures:

1. **Bridge depth holes** (:func:`~ved_data.perception.depth_holes.bridge_depth_holes`): invalid
   pixels within ``hole_bridge_px`` of a measurement take its depth, so the fill crosses the
   invalid bands real sensors leave on the wrist and the arm's silhouette.
2. **What is connected to the hand (depth continuity).** ``cv2.floodFill`` on the (bridged) depth,
   4-connected, neighbour steps below ``depth_step_m``, from seeds at the landmark pixels whose
   depth agrees with the 3D landmark. A body or wall behind the hand is separated by its depth
   jump.
3. **The hand: near the skeleton, and skin.** A connected pixel belongs to the hand when its
   point lies within ``finger_bound_m`` / ``palm_bound_m`` of a bone of the 3D skeleton *and*
   either its chroma fits the skin sampled this frame on the bones themselves
   (:mod:`~ved_data.perception.skin_model`) or it lies inside the finger itself (joint radius +
   ``surface_margin_m``). A held object touches the fingers but is not skin: the mask stops at
   the hand's surface. (Depth-only input keeps every bounded pixel: nothing else tells a
   fingertip from the object it presses on.)
4. **The arm: traced, not assumed** (:func:`~ved_data.perception.arm_tracing.trace_arm`): from the
   wrist, slab by slab along a slowly turning axis through the connected region, to the image
   border or the body; the grasp zone is never part of it.
5. **Silhouette.** Invalid or mixed ("flying") depth pixels within ``silhouette_band_px`` of the
   arm join the mask: they carry the arm's colour and would put arm-coloured points anywhere
   between the arm and the background. Near or inside the hand they join it only when their
   colour is skin (an unmeasured patch of the held object stays).
6. **Margin.** The region is dilated with a ``dilation_px`` square kernel (:data:`MASK_DILATION_PX`
   = 10, the paper's "kernel size of 10"), except into pixels of the grasp zone (within
   ``grasp_zone_m`` of the thumb-index midpoint) whose colour is not skin: the held object.

When the 3D landmarks are missing but 2D ones exist, the mask falls back to the dilated convex
hull of the 2D landmarks (``MaskInfo.method == 'landmark_hull'``; no forearm).

Storage: :mod:`ved_data.perception.mask_codec` (re-exported here as ``encode_masks`` / ``decode_masks``).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ved_data.errors import VedError
from ved_data.perception.arm_tracing import ArmTraceConfig, trace_arm
from ved_data.perception.depth_holes import bridge_depth_holes
from ved_data.perception.landmarks import NUM_LANDMARKS
from ved_data.perception.mask_codec import decode_masks, encode_masks  # noqa: F401 (re-exported)
from ved_data.perception.lifting import HAND_JOINT_RADIUS_M, backproject, check_intrinsics, sample_landmark_depth
from ved_data.perception.skin_model import fit_skin_model, skin_compatible, to_ycrcb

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
THUMB_TIP = 4
INDEX_TIP = 8
#: Half-size (pixels) of the window where the wrist's surface depth is read.
WRIST_WINDOW_PX = 7
#: Kernel (pixels) of the closing that fills colour-test holes inside the traced arm.
ARM_CLOSING_PX = 15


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
    surface_margin_m: float = 0.004
    """A point within a joint's radius plus this of a bone is inside the finger whatever its colour."""
    grasp_zone_m: float = 0.06
    """Radius around the thumb-index midpoint where a held object may touch the hand; the arm
    never enters it and non-skin pixels there are never added by the dilation."""
    skin_max_distance: float = 3.0
    """Chroma distance (Mahalanobis, in sample standard deviations) within which a pixel is skin."""
    finger_skin_max_distance: float = 6.0
    """The same, for pixels inside a finger's own radius of its bone."""
    hole_bridge_px: int = 12
    """Invalid depth pixels this close to a measurement take its depth, so the fill crosses them."""
    silhouette_band_px: int = 12
    """Invalid or mixed-depth pixels this close to the traced arm belong to the mask."""
    arm_radius_m: float = 0.045
    """Largest distance of an arm point from the traced axis at the wrist (it grows 10 cm per metre)."""
    arm_max_fill: float = 0.85
    """The trace ends at a slab filled out to this fraction of the radius: a wide surface, not an arm."""
    arm_max_length_m: float = 0.9
    """Longest traced arm (wrist to shoulder)."""
    arm_max_turn_deg: float = 30.0
    """Largest turn of the traced axis per 4 cm step."""
    trace_arm: bool = True
    """Follow the forearm from the wrist; False masks the hand alone."""
    work_width_px: int = 640
    """Wider frames are masked at this width and the mask scaled back (nearest): the mask's
    geometry is centimetres and its margin 10 px, so a 720p or 1080p frame need not pay 3-7x
    the pixel work of a 640-wide one. 0 = always full resolution."""
    skeleton_front_m: float = 0.08
    """A joint's measured skin depth may lie this far in front of its lifted position and still be used."""
    skeleton_back_m: float = 0.03
    """...or this far behind it."""
    seed_tolerance_m: float = 0.04
    """A landmark pixel seeds the fill only if its depth is within this of the 3D landmark's z."""
    seed_search_radius_px: int = 2
    min_depth_m: float = 0.1
    max_depth_m: float = 5.0

    def __post_init__(self) -> None:
        if self.dilation_px < 0 or self.depth_step_m <= 0:
            raise VedError(f"MaskConfig: dilation_px >= 0 and depth_step_m > 0 needed, got "
                           f"{self.dilation_px}, {self.depth_step_m}")
        if self.hole_bridge_px < 0 or self.silhouette_band_px < 0:
            raise VedError(f"MaskConfig: hole_bridge_px and silhouette_band_px must be >= 0, got "
                           f"{self.hole_bridge_px}, {self.silhouette_band_px}")

    @property
    def arm(self) -> ArmTraceConfig:
        return ArmTraceConfig(radius_m=self.arm_radius_m, max_length_m=self.arm_max_length_m,
                              max_turn_deg=self.arm_max_turn_deg, max_fill=self.arm_max_fill)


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
    arm_px: int = 0
    """Pixels of the traced arm (before dilation)."""
    skin_samples: int = 0
    """Pixels the frame's skin colour model was learned from (0: no colour model)."""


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
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bones of the 3D hand skeleton with their distance bounds and radii.

    A landmark whose parent is missing is joined to its nearest present ancestor; a present
    landmark with no present ancestor becomes a zero-length bone (a sphere).

    Returns:
        starts ``(B, 3)``, ends ``(B, 3)``, bounds ``(B,)`` (how far the hand may reach from each
        bone) and radii ``(B,)`` (the bone's own skin radius, :data:`HAND_JOINT_RADIUS_M` of its
        distal joint), all in metres, and ``(B,)`` bool: the bone is a finger's (not the palm's).
    """
    present = np.all(np.isfinite(landmarks_cam), axis=1)
    starts, ends, bounds, radii, fingers = [], [], [], [], []
    for child in range(NUM_LANDMARKS):           # 21 fixed landmarks: a loop over the model, not data
        if not present[child]:
            continue
        parent = LANDMARK_PARENT[child]
        while parent >= 0 and not present[parent]:
            parent = LANDMARK_PARENT[parent]
        starts.append(landmarks_cam[parent] if parent >= 0 else landmarks_cam[child])
        ends.append(landmarks_cam[child])
        bounds.append(palm_bound_m if child in PALM_CHILDREN or child == WRIST else finger_bound_m)
        radii.append(HAND_JOINT_RADIUS_M[child])
        fingers.append(child not in PALM_CHILDREN and child != WRIST)
    for a, b in PALM_CROSS_BONES:
        if present[a] and present[b]:
            starts.append(landmarks_cam[a])
            ends.append(landmarks_cam[b])
            bounds.append(palm_bound_m)
            radii.append(HAND_JOINT_RADIUS_M[b])
            fingers.append(False)
    return (np.asarray(starts).reshape(-1, 3), np.asarray(ends).reshape(-1, 3), np.asarray(bounds, dtype=float),
            np.asarray(radii, dtype=float), np.asarray(fingers, dtype=bool))


def forearm_axis(landmarks_cam: np.ndarray) -> np.ndarray | None:
    """``(3,)`` unit vector wrist - middle MCP (pointing up the forearm), or None if unknown."""
    wrist, mcp = landmarks_cam[WRIST], landmarks_cam[MIDDLE_MCP]
    if not (np.all(np.isfinite(wrist)) and np.all(np.isfinite(mcp))):
        return None
    direction = wrist - mcp
    norm = np.linalg.norm(direction)
    return direction / norm if norm > 1e-6 else None


def _region_points(cols: np.ndarray, rows: np.ndarray, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``(N, 3)`` camera points of pixels (``lifting.backproject``'s arithmetic), laid out one
    coordinate after the other in memory (a ``(3, N)`` array seen transposed).

    The region connected to the hand often holds most of the frame (a hand on the table reaches
    the table and everything touching it), and NumPy reduces an ``(N, 3)`` array over its points
    several times slower when each point's three values lie together; every per-point pass here
    (box tests, voxel keys, minima, sums) reads one coordinate at a time instead."""
    fx, fy, cx, cy = K
    z = np.asarray(depth, dtype=np.float64)
    points = np.empty((3, z.shape[0]), dtype=np.float64)
    np.multiply((cols.astype(np.float64) - cx) / fx, z, out=points[0])
    np.multiply((rows.astype(np.float64) - cy) / fy, z, out=points[1])
    points[2] = z
    return points.T


def _skeleton_distances(points: np.ndarray, starts: np.ndarray, ends: np.ndarray, reach: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Distances of the points near the hand to every bone, in one pass.

    Returns ``(in_box, distances)``: ``(N,)`` bool for the points inside the skeleton's bounding
    box grown by ``reach`` (most points are far from the hand) and ``(n, B)`` distances of those
    points to each bone."""
    in_box = np.zeros(points.shape[0], dtype=bool)
    if starts.shape[0] == 0:
        return in_box, np.zeros((0, 0))
    low = np.minimum(starts, ends).min(axis=0) - reach
    high = np.maximum(starts, ends).max(axis=0) + reach
    in_box = _in_box(points, low, high)
    p = points[in_box].astype(np.float32)
    starts32 = starts.astype(np.float32)
    axis = (ends - starts).astype(np.float32)
    length_sq = np.maximum(np.sum(axis ** 2, axis=1), np.float32(1e-12))
    rel = p[:, None, :] - starts32[None]                                  # (n, B, 3)
    s = np.clip(np.einsum("nbk,bk->nb", rel, axis) / length_sq, 0.0, 1.0)
    rel -= s[..., None] * axis[None]
    return in_box, np.sqrt(np.einsum("nbk,nbk->nb", rel, rel))


def _in_box(points: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """``(N,)`` bool: ``low <= point <= high`` on every axis (one column at a time: a frame's
    connected region can hold every pixel, and a reduction over rows of three is slow)."""
    inside = (points[:, 0] >= low[0]) & (points[:, 0] <= high[0])
    for k in (1, 2):
        inside &= (points[:, k] >= low[k]) & (points[:, k] <= high[k])
    return inside


def _within(in_box: np.ndarray, distances: np.ndarray, bounds: np.ndarray, bones: np.ndarray | None = None
            ) -> np.ndarray:
    """``(N,)`` bool: within ``bounds[b]`` of some bone ``b`` (of ``bones`` only, if given)."""
    out = np.zeros(in_box.shape[0], dtype=bool)
    if distances.size:
        close = distances <= bounds[None]
        if bones is not None:
            close &= bones[None]
        out[in_box] = close.any(axis=1)
    return out


def skeleton_on_measured_surface(depth: np.ndarray, landmarks_px: np.ndarray, landmarks_cam: np.ndarray,
                                 K: np.ndarray, config: MaskConfig) -> np.ndarray:
    """``(21, 3)`` skeleton for the mask: each joint at its measured skin depth where that is plausible.

    The lifted landmarks come from one similarity fit of MediaPipe's hand model; on real stereo
    depth the fit was found to bend the hand, wrist and fingertips 5-7 cm behind the skin that
    the depth shows at their own pixels, so bounds around those bones missed the back of the hand.
    The mask needs where the hand *is*: a joint whose robust depth sample lies between
    ``skeleton_front_m`` in front of and ``skeleton_back_m`` behind its lifted position is put on
    its ray at that depth plus its joint radius; the others keep the lifted position."""
    samples, _ = sample_landmark_depth(depth, landmarks_px)
    joints = np.array(landmarks_cam, dtype=np.float64)
    radius = np.asarray(HAND_JOINT_RADIUS_M)
    z = samples + radius
    usable = np.isfinite(z) & np.all(np.isfinite(joints), axis=1) & np.all(np.isfinite(landmarks_px), axis=1)
    usable &= (z >= joints[:, 2] - config.skeleton_front_m) & (z <= joints[:, 2] + config.skeleton_back_m)
    if usable.any():
        joints[usable] = backproject(np.asarray(landmarks_px)[usable], z[usable], K)
    return joints


def _wrist_surface_point(depth: np.ndarray, reachable: np.ndarray, landmarks_px: np.ndarray,
                         landmarks_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Where the arm starts: the measured surface at the wrist's pixel.

    The lifted wrist is a joint centre placed by the hand fit, and on real stereo depth it was
    found up to 7 cm off along the ray; the trace needs a point on the connected surface. Falls
    back to the lifted wrist when the pixel's window has no connected depth."""
    x, y = landmarks_px[WRIST]
    if not (np.isfinite(x) and np.isfinite(y)):
        return landmarks_cam[WRIST]
    r = WRIST_WINDOW_PX
    col, row = int(round(x)), int(round(y))
    y0, y1 = max(0, row - r), min(depth.shape[0], row + r + 1)
    x0, x1 = max(0, col - r), min(depth.shape[1], col + r + 1)
    window = depth[y0:y1, x0:x1][reachable[y0:y1, x0:x1]]
    if window.size == 0:
        return landmarks_cam[WRIST]
    return backproject(np.array([[x, y]]), np.array([np.median(window)]), K)[0]


def grasp_point(landmarks_cam: np.ndarray) -> np.ndarray | None:
    """``(3,)`` midpoint of the thumb and index tips (where a held object is), or None."""
    tips = landmarks_cam[[THUMB_TIP, INDEX_TIP]]
    return tips.mean(axis=0) if np.all(np.isfinite(tips)) else None


def _in_grasp_zone(points: np.ndarray, landmarks_cam: np.ndarray, radius_m: float) -> np.ndarray:
    centre = grasp_point(landmarks_cam)
    if centre is None:
        return np.zeros(points.shape[0], dtype=bool)
    distance_sq = (points[:, 0] - centre[0]) ** 2 + (points[:, 1] - centre[1]) ** 2 + (points[:, 2] - centre[2]) ** 2
    return distance_sq <= radius_m ** 2


def _mixed_depth_pixels(depth: np.ndarray, step_m: float, size: int = 5) -> np.ndarray:
    """``(H, W)`` bool: "flying" pixels, whose depth lies strictly between the near and the far
    surface of their ``size`` window (a depth camera's mixed returns on a silhouette). The far
    surface's own pixels next to an edge are not mixed."""
    kernel = np.ones((size, size), dtype=np.uint8)
    high = cv2.dilate(depth, kernel)
    low = cv2.erode(np.where(depth > 0, depth, np.float32(np.inf)).astype(np.float32), kernel)
    return (depth > 0) & (depth > low + step_m) & (depth < high - step_m)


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


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """``mask`` with every background region not connected to the image border filled."""
    outside = np.zeros((mask.shape[0] + 2, mask.shape[1] + 2), dtype=np.uint8)
    outside[1:-1, 1:-1] = mask.astype(np.uint8)
    cv2.floodFill(outside, None, (0, 0), 2)
    return outside[1:-1, 1:-1] != 2


def _close(mask: np.ndarray, size: int) -> np.ndarray:
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    return cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, kernel).astype(bool)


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
    """Mask of the hand and arm in one frame (the steps are in the module docstring).

    Frames wider than ``config.work_width_px`` are masked at that width (depth resampled by
    nearest neighbour, so no depths are mixed; the dilation kernel scaled alike) and the mask is
    scaled back by nearest neighbour.

    Args:
        depth_m: ``(H, W)`` float depth in metres (0 = hole), registered to the landmarks' image.
        landmarks_px: ``(21, 2)`` pixel landmarks (NaN rows = unknown).
        landmarks_cam: ``(21, 3)`` camera-frame 3D landmarks (e.g. ``LiftResult.landmarks_cam``).
        K: intrinsics ``(fx, fy, cx, cy)``.
        config: bounds, continuity and dilation settings.
        color: ``(H, W, 3)`` uint8 RGB of the same frame; without it the mask is geometric only.

    Returns:
        ``(H, W)`` bool mask and a :class:`MaskInfo` (pixel counts at the working resolution).
    """
    config = config or MaskConfig()
    depth = np.asarray(depth_m)
    height, width = depth.shape[:2]
    if not config.work_width_px or width <= config.work_width_px:
        return _embodiment_mask(depth_m, landmarks_px, landmarks_cam, K, config, color)
    scale = config.work_width_px / width
    size = (config.work_width_px, max(1, int(round(height * scale))))
    sx, sy = size[0] / width, size[1] / height
    fx, fy, cx, cy = check_intrinsics(K)
    small_K = (fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5)
    small_px = (np.asarray(landmarks_px, dtype=np.float64) + 0.5) * [sx, sy] - 0.5
    small_depth = cv2.resize(np.asarray(depth, dtype=np.float32), size, interpolation=cv2.INTER_NEAREST)
    small_color = cv2.resize(np.asarray(color), size, interpolation=cv2.INTER_AREA) if color is not None else None
    small_config = replace(config, work_width_px=0,
                           dilation_px=int(round(config.dilation_px * scale)),
                           hole_bridge_px=int(round(config.hole_bridge_px * scale)),
                           silhouette_band_px=int(round(config.silhouette_band_px * scale)))
    small_mask, info = _embodiment_mask(small_depth, small_px, landmarks_cam, small_K, small_config, small_color)
    mask = cv2.resize(small_mask.astype(np.uint8), (width, height), interpolation=cv2.INTER_NEAREST).astype(bool)
    return mask, info


def _embodiment_mask(depth_m: np.ndarray, landmarks_px: np.ndarray, landmarks_cam: np.ndarray,
                     K: Iterable[float], config: MaskConfig,
                     color: np.ndarray | None = None) -> tuple[np.ndarray, MaskInfo]:
    """:func:`embodiment_mask` at the frame's own resolution (same arguments)."""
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

    raw_valid = (depth > config.min_depth_m) & (depth < config.max_depth_m)
    measured = np.where(raw_valid, depth, np.float32(0.0))
    landmarks_cam = skeleton_on_measured_surface(measured, landmarks_px, landmarks_cam, k, config)
    filled, _ = bridge_depth_holes(measured, config.hole_bridge_px, config.min_depth_m)
    valid = filled > config.min_depth_m
    seeds = _seed_pixels(filled, valid, landmarks_px, landmarks_cam, config)
    axis = forearm_axis(landmarks_cam)
    if seeds.shape[0] == 0:
        mask = _landmark_hull_mask(depth.shape, landmarks_px, config)
        logger.debug("mask: no landmark pixel had consistent depth; falling back to the landmark hull")
        return mask, MaskInfo("landmark_hull", 0, 0, int(mask.sum()), axis)

    # Everything depth-connected to the hand; only those pixels can be hand or arm.
    reachable = _flood(filled, valid, seeds, config.depth_step_m)
    rows, cols = np.nonzero(reachable)
    points = _region_points(cols, rows, filled[rows, cols], k)
    starts, ends, bounds, radii, finger_bones = skeleton_segments(landmarks_cam, config.finger_bound_m,
                                                                  config.palm_bound_m)
    in_box, distances = _skeleton_distances(points, starts, ends, float(bounds.max()) if bounds.size else 0.0)
    near_hand = _within(in_box, distances, bounds)
    near_fingers = _within(in_box, distances, bounds, finger_bones)
    inside_finger = _within(in_box, distances, radii + config.surface_margin_m)
    grasp_zone = _in_grasp_zone(points, landmarks_cam, config.grasp_zone_m)

    ycrcb = to_ycrcb(np.asarray(color)) if color is not None else None
    skin_model = None
    if ycrcb is not None:
        skin_model = fit_skin_model(ycrcb[rows[inside_finger & ~grasp_zone], cols[inside_finger & ~grasp_zone]])
    if skin_model is not None:
        hand = np.zeros_like(near_hand)
        colour = ycrcb[rows[near_hand], cols[near_hand]]
        skin = skin_compatible(colour, skin_model, config.skin_max_distance)
        # Inside a finger's own radius the colour test is looser (shading, nails), not absent:
        # MediaPipe's bones run over the object where the fingers are hidden behind it.
        loose = skin_compatible(colour, skin_model, config.finger_skin_max_distance)
        hand[near_hand] = skin | (inside_finger[near_hand] & loose)
    else:
        hand = near_hand           # depth-only input: nothing tells a fingertip from what it touches

    arm = np.zeros_like(hand)
    if config.trace_arm and axis is not None:
        # Near the fingers only the hand rule decides (an object there is not arm); a sleeve at the
        # wrist is arm even though it is not skin.
        wrist = _wrist_surface_point(filled, reachable, landmarks_px, landmarks_cam, k)
        traced, core = trace_arm(points, wrist, axis, config.arm)
        tube = traced & ~grasp_zone & ~near_fingers
        arm = tube.copy()
        if ycrcb is not None:
            # The arm may wear a sleeve: its colour is sampled on the tube's core, and a tube pixel
            # must fit the skin or that sample (the table beside a resting arm fits neither).
            models = [m for m in (skin_model, fit_skin_model(ycrcb[rows[core & tube], cols[core & tube]])) if m]
            if models:
                candidates = np.flatnonzero(tube)
                colour = ycrcb[rows[candidates], cols[candidates]]
                fits = np.logical_or.reduce([skin_compatible(colour, m, config.skin_max_distance) for m in models])
                arm[candidates[~fits]] = False
    hand_allowed = np.zeros(depth.shape, dtype=bool)
    hand_allowed[rows[hand], cols[hand]] = True
    region_seeds = _seed_pixels(filled, hand_allowed, landmarks_px, landmarks_cam, config)
    if region_seeds.shape[0] == 0:
        mask = _landmark_hull_mask(depth.shape, landmarks_px, config)
        return mask, MaskInfo("landmark_hull", 0, 0, int(mask.sum()), axis)
    region = _flood(filled, hand_allowed, region_seeds, config.depth_step_m)
    # The arm is connected by construction (traced through the connected region from the wrist);
    # it need not connect through pixels the hand's colour test kept (a dark forearm, a light palm).
    arm_map = np.zeros(depth.shape, dtype=bool)
    arm_map[rows[arm], cols[arm]] = True
    if arm_map.any():
        # Shadowed or specular patches inside the arm fail the colour test; close them within the tube.
        tube_map = np.zeros(depth.shape, dtype=bool)
        tube_map[rows[tube], cols[tube]] = True
        arm_map |= _close(arm_map, ARM_CLOSING_PX) & tube_map
    region |= arm_map
    if config.silhouette_band_px > 0:
        unreliable = ~raw_valid | _mixed_depth_pixels(measured, config.depth_step_m)
        band_kernel = 2 * config.silhouette_band_px + 1
        if arm_map.any():
            region |= _dilate(arm_map, band_kernel) & ~region & unreliable
        # Unmeasured pixels inside or beside the hand (a stereo camera loses smooth skin) belong to
        # it when they look like it; an unmeasured patch of the held object does not.
        holes = _fill_holes(region)
        if skin_model is None:
            near = holes & ~region & unreliable
        else:
            near = (holes | _dilate(region, band_kernel)) & ~region & unreliable
            near_rows, near_cols = np.nonzero(near)
            skin_like = skin_compatible(ycrcb[near_rows, near_cols], skin_model, config.skin_max_distance)
            near[near_rows[~skin_like], near_cols[~skin_like]] = False
        region |= near
    mask = _dilate(region, config.dilation_px)
    if skin_model is not None:
        mask &= ~_object_pixels_in_margin(mask & ~region, filled, ycrcb, skin_model, landmarks_cam, k, config)
    info = MaskInfo("depth_region", int(region_seeds.shape[0]), int(region.sum()), int(mask.sum()), axis,
                    arm_px=int(arm_map.sum()), skin_samples=skin_model.num_samples if skin_model else 0)
    return mask, info


def _object_pixels_in_margin(margin: np.ndarray, depth: np.ndarray, ycrcb: np.ndarray, skin_model,
                             landmarks_cam: np.ndarray, K: np.ndarray, config: MaskConfig) -> np.ndarray:
    """``(H, W)`` bool: dilation-margin pixels in the grasp zone that are not skin (the held object).

    Elsewhere the margin stays whatever its colour: it covers the hand's fringe (flying pixels,
    a colour-depth offset), and on the labelled real frames dropping non-skin margin pixels that
    continue at the hand's depth cost more arm than it saved object."""
    rows, cols = np.nonzero(margin)
    out = np.zeros(margin.shape, dtype=bool)
    if rows.size == 0:
        return out
    z = depth[rows, cols].astype(np.float64)
    zone = (z > config.min_depth_m) & _in_grasp_zone(backproject(np.stack([cols, rows], axis=1), z, K),
                                                      landmarks_cam, config.grasp_zone_m)
    zone &= ~skin_compatible(ycrcb[rows, cols], skin_model, config.skin_max_distance)
    out[rows[zone], cols[zone]] = True
    return out
