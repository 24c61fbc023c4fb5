"""Metric 3D hand landmarks in the camera frame, from 2D landmarks + depth + MediaPipe's 3D shape.

Why: the gripper frame needs the thumb and index tips in metres in the camera frame. Reading
depth at a landmark's pixel alone fails on exactly the frames that matter: depth holes (0),
"flying pixels" on the hand's silhouette (values between hand and background), and fingertips
hidden behind other fingers or the grasped object. MediaPipe's *world* landmarks give the hand's
metric 3D shape (hand-centred, no absolute position). We combine both:

1. **Robust depth per landmark** (:func:`sample_landmark_depth`): the median of the *nearest*
   well-supported depth cluster in a small window around the pixel, which rejects holes, flying
   pixels and lone spikes.
2. **Surface to joint.** A depth sample lies on the skin, while landmarks are joint-like (their
   centres sit 6-20 mm behind the visible surface). Each sample is pushed back along its camera
   ray by that landmark's joint radius (:data:`HAND_JOINT_RADIUS_M`).
3. **Robust fit** (:func:`robust_rigid_fit`): rotation + translation of the world landmarks onto
   those points, plus a clipped scale by default (MediaPipe's world landmarks follow an average
   hand size, 20-27% small on an adult hand), RANSAC over 3-point subsets (MSAC scoring), then
   re-fitted on the inliers. The fitted model completes every landmark, occluded ones included.
4. **Outputs** (:class:`LiftResult`): ``joints_cam`` = the fitted model; ``landmarks_cam`` =
   the fitted joints moved onto the rays through their 2-D landmarks (the fit gives depth, the
   2-D detector the direction) for landmarks 0-3, 5-7, ..., and *surface* points for the five
   fingertips, because the grasp point is defined as the midpoint of the thumb-tip and
   index-tip surface points (see ``shared/notes/synthetic-hand-bench.md``).
5. **Fingertips** (:func:`_fingertip_points`): a tip's depth sample is used unless it lies on an
   *occluder* (nearer than the model by ``occlusion_margin_m``, or - for the thumb tucked behind
   the hand - on another finger) or on the background. Otherwise the tip goes on the ray through
   its 2-D landmark, at the model's depth but behind the occluder. MediaPipe's 3-D thumb was
   found 1-6 cm too near the camera, so :func:`lift_episode` then re-places such hidden tips at
   the model's depth corrected by the sample-model depth gap of the nearest frames where the
   tip was seen (:func:`self_calibrate_hidden_tips`).

Depth is assumed registered to the colour image (same pixel grid and intrinsics), in metres,
0 = no measurement. Intrinsics ``K`` are ``(fx, fy, cx, cy)``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from ved_data.errors import VedError
from ved_data.perception.landmarks import NUM_LANDMARKS, EpisodeLandmarks, FrameFlag, is_valid_flag

logger = logging.getLogger(__name__)

#: Landmark indices of the five fingertips (thumb, index, middle, ring, pinky).
FINGERTIP_IDS = (4, 8, 12, 16, 20)
THUMB_TIP = 4
#: Knuckles (MCP) and middle joints (PIP) of the four fingers: a thumb-tip sample on one of them
#: is on the back or side of the hand, in front of a tucked thumb. Their DIPs and tips are left
#: out because a grasping thumb touches those (pinch, tripod grasp).
THUMB_OCCLUDER_LANDMARKS = (5, 6, 9, 10, 13, 14, 17, 18)
#: Distance (m) from each landmark's joint centre to the visible skin, MediaPipe order: wrist;
#: thumb CMC, MCP, IP, tip; then index, middle, ring, pinky MCP, PIP, DIP, tip. Typical adult values.
HAND_JOINT_RADIUS_M: tuple[float, ...] = (
    0.020,
    0.015, 0.011, 0.009, 0.007,
    0.012, 0.009, 0.008, 0.007,
    0.012, 0.009, 0.008, 0.007,
    0.011, 0.009, 0.008, 0.007,
    0.010, 0.008, 0.007, 0.006,
)


@dataclass
class LiftConfig:
    """Settings of the depth lifting and rigid fit (metres and pixels)."""

    window_radius_px: int = 3
    """Half-size of the square depth window sampled around each landmark (3 -> 7x7)."""
    min_depth_m: float = 0.1
    max_depth_m: float = 3.0
    cluster_gap_m: float = 0.015
    """Sorted window depths further apart than this start a new cluster."""
    min_cluster_fraction: float = 0.2
    """A cluster must hold this fraction of the window's valid samples to count (flying pixels don't)."""
    min_cluster_samples: int = 3
    min_valid_landmarks: int = 6
    """Fewer landmarks with a depth sample than this: the frame is flagged ``depth_missing``."""
    inlier_threshold_m: float = 0.02
    """Rigid-fit inlier distance (covers MediaPipe's shape error plus depth noise)."""
    min_inliers: int = 6
    max_fit_residual_m: float = 0.012
    """RMS inlier residual above which a frame is flagged ``fit_residual_high``, unless the episode's
    own residuals say this sensor is noisier (see ``residual_spread``)."""
    residual_spread: float = 4.0
    """Episode threshold: a frame's residual is high only above ``max_fit_residual_m`` *and* the
    episode's median residual plus this many robust standard deviations (1.4826 MAD). The fit
    residual mixes MediaPipe's shape error with the depth noise of the sensor at that distance;
    fixed millimetres tuned on generated depth flagged half of a real ToF episode of 12 identical
    frames (residuals 10.6-12.6 mm, threshold 12)."""
    max_fit_residual_cap_m: float = 0.03
    """...but a residual above this is always high (the fit has failed, whatever the sensor)."""
    estimate_scale: bool = True
    """Fit a scale too. MediaPipe's world landmarks follow an average hand size (measured on the
    project's 192 mm synthetic hand they came out 0.73-0.80x too small), so a rigid-only fit
    misplaces the fingertips by centimetres; depth fixes the scale."""
    scale_range: tuple[float, float] = (0.7, 1.6)
    """Allowed scale of the world landmarks (clipped), so that a few bad samples cannot shrink the hand."""
    ransac_hypotheses: int = 64
    refine_iterations: int = 4
    surface_consistency_m: float = 0.015
    """A measured skin point replaces the fit's prediction when they agree within this distance."""
    fingertip_bone_tolerance_m: float = 0.02
    """A measured fingertip is also kept when its distance to the nearest measured joint of the same
    finger matches the (scaled) MediaPipe bone length within this tolerance: MediaPipe's 3D thumb
    is often centimetres off in depth while the depth sample is right; an occluder in front of the
    tip or background behind it breaks the bone length and is rejected."""
    continuity_step_m: float = 0.012
    """Largest depth step between neighbouring samples along a finger's distal segment (DIP to
    tip in the image) for the tip to count as continuous with its seen DIP joint; an object in
    front of the tip makes a step of centimetres (see :func:`fingertips_continuous_with_finger`)."""
    continuity_samples: int = 8
    """Depth samples along that segment, ends included."""
    occlusion_margin_m: float = 0.025
    """A fingertip sample nearer the camera than the fitted hand's surface by more than this is
    taken to be an occluder in front of the tip (the grasped object, or the hand itself when the
    thumb is tucked behind the palm) and is not used as the tip - unless the depth runs on to it
    without a step from its finger's seen DIP (see :func:`fingertips_continuous_with_finger`).
    Above the fit's own fingertip depth error (seen index-tip samples lay up to ~3 cm in front of
    the model on the synthetic benchmark; occluders 2-8 cm); 20 mm and 35 mm both scored worse."""
    max_behind_model_m: float = 0.1
    """A fingertip sample farther than the fitted surface by up to this is kept: MediaPipe's 3D
    thumb was measured 4-9 cm too near the camera while the sample was right. Beyond it, the
    sample is kept only if it keeps the finger's bone length (else it is background)."""
    thumb_on_finger_m: float = 0.03
    """A thumb-tip sample this close to the sample of a finger's knuckle or middle joint
    (:data:`THUMB_OCCLUDER_LANDMARKS`) lies on that finger: the thumb is tucked behind the hand.
    On the synthetic benchmark a seen thumb tip was >= 48 mm from all of them, a thumb tip
    sampled on the index finger 7-22 mm from the index PIP."""
    occluded_tip_gap_m: float = 0.014
    """An occluded tip lies at least this far behind its occluder (about a fingertip's thickness)."""
    tip_offset_frames: int = 6
    """Episode self-calibration: a hidden fingertip takes the median depth gap between its sample
    and the model over this many nearest frames where it was seen, because MediaPipe's error on
    a finger (the thumb above all) is largely a steady shape error; 0 disables it."""
    joint_radius_m: tuple[float, ...] = field(default_factory=lambda: HAND_JOINT_RADIUS_M)
    seed: int = 0
    """RANSAC seed, so that re-runs give identical results."""

    def __post_init__(self) -> None:
        if len(self.joint_radius_m) != NUM_LANDMARKS:
            raise VedError(f"joint_radius_m needs {NUM_LANDMARKS} values, got {len(self.joint_radius_m)}")
        if self.window_radius_px < 0:
            raise VedError(f"window_radius_px must be >= 0, got {self.window_radius_px}")


@dataclass
class LiftResult:
    """One frame's camera-frame 3D hand (all arrays NaN when the frame has no fit).

    Attributes:
        landmarks_cam: ``(21, 3)`` joints (the fit's depth on each 2-D landmark's ray), with surface
            points at the fingertips (use this).
        joints_cam: ``(21, 3)`` fitted MediaPipe world landmarks (joint centres).
        surface_cam: ``(21, 3)`` skin point on each landmark's camera ray.
        measured_cam: ``(21, 3)`` back-projected depth samples; NaN where the window had none.
        inliers: ``(21,)`` bool, samples the rigid fit kept.
        T_cam_hand: ``(4, 4)`` rotation + translation taking MediaPipe's hand-centred world frame
            into the camera (the world landmarks are scaled by ``scale`` first).
        residual_m: RMS distance of the inliers to the fit.
        num_inliers: how many samples the fit kept.
        flag: :class:`~ved_data.perception.landmarks.FrameFlag` bits (``depth_missing``, ...).
        scale: fitted scale of the world landmarks (1.0 for a rigid fit; NaN without a fit).
    """

    landmarks_cam: np.ndarray
    joints_cam: np.ndarray
    surface_cam: np.ndarray
    measured_cam: np.ndarray
    inliers: np.ndarray
    T_cam_hand: np.ndarray
    residual_m: float
    num_inliers: int
    flag: int
    scale: float = float("nan")
    tip_measured: np.ndarray = field(default_factory=lambda: np.zeros(NUM_LANDMARKS, dtype=bool))
    """``(21,)`` bool, True at fingertips whose output is the depth sample itself."""
    tip_occluded: np.ndarray = field(default_factory=lambda: np.zeros(NUM_LANDMARKS, dtype=bool))
    """``(21,)`` bool, True at fingertips whose sample lies on another part of the hand in front
    (the thumb tip on another finger, see ``thumb_on_finger_m``)."""

    @property
    def valid(self) -> bool:
        return bool(is_valid_flag(self.flag))


@dataclass
class EpisodeLift:
    """:class:`LiftResult` fields stacked over ``T`` frames (``(T, 21, 3)``, ``(T,)``, ...).

    ``flag`` also carries the landmark stage's flags, so ``valid`` is the frame's final verdict.
    """

    landmarks_cam: np.ndarray
    joints_cam: np.ndarray
    surface_cam: np.ndarray
    measured_cam: np.ndarray
    inliers: np.ndarray
    T_cam_hand: np.ndarray
    residual_m: np.ndarray
    num_inliers: np.ndarray
    flag: np.ndarray
    valid: np.ndarray
    scale: np.ndarray
    tip_measured: np.ndarray = field(default_factory=lambda: np.zeros((0, NUM_LANDMARKS), dtype=bool))
    """``(T, 21)`` bool, True at fingertips whose output is their own depth sample (seen by the
    camera); False where the tip was placed on its 2-D ray behind an occluder or at the model."""

    @property
    def num_frames(self) -> int:
        return int(self.flag.shape[0])


# --------------------------------------------------------------------------- camera geometry


def check_intrinsics(K: Iterable[float]) -> np.ndarray:
    """``(4,)`` float64 ``(fx, fy, cx, cy)``; raises on anything else."""
    k = np.asarray(K, dtype=np.float64).reshape(-1)
    if k.shape != (4,) or not np.all(np.isfinite(k)) or k[0] <= 0 or k[1] <= 0:
        raise VedError(f"intrinsics must be (fx, fy, cx, cy) with fx, fy > 0, got {np.asarray(K).tolist()}")
    return k


def backproject(pixels: np.ndarray, depth_m: np.ndarray, K: Iterable[float]) -> np.ndarray:
    """``(N, 2)`` pixels (x, y) at ``(N,)`` depths (z, metres) -> ``(N, 3)`` camera points."""
    pixels = np.asarray(pixels, dtype=np.float64)
    depth_m = np.asarray(depth_m, dtype=np.float64)
    if pixels.ndim != 2 or pixels.shape[1] != 2 or depth_m.shape != pixels.shape[:1]:
        raise VedError(f"backproject: pixels (N, 2) and depth (N,), got {pixels.shape} and {depth_m.shape}")
    fx, fy, cx, cy = check_intrinsics(K)
    x = (pixels[:, 0] - cx) / fx * depth_m
    y = (pixels[:, 1] - cy) / fy * depth_m
    return np.stack([x, y, depth_m], axis=1)


def project(points_cam: np.ndarray, K: Iterable[float]) -> np.ndarray:
    """``(N, 3)`` camera points -> ``(N, 2)`` pixels (x, y)."""
    points_cam = np.asarray(points_cam, dtype=np.float64)
    if points_cam.ndim != 2 or points_cam.shape[1] != 3:
        raise VedError(f"project: points must be (N, 3), got {points_cam.shape}")
    fx, fy, cx, cy = check_intrinsics(K)
    z = points_cam[:, 2]
    return np.stack([fx * points_cam[:, 0] / z + cx, fy * points_cam[:, 1] / z + cy], axis=1)


def _check_depth(depth_m: np.ndarray) -> np.ndarray:
    depth_m = np.asarray(depth_m)
    if depth_m.ndim != 2 or not np.issubdtype(depth_m.dtype, np.floating):
        raise VedError(f"depth must be a float (H, W) image in metres, got {depth_m.dtype} {depth_m.shape}")
    return depth_m


# --------------------------------------------------------------------------- robust depth


def sample_landmark_depth(depth_m: np.ndarray, landmarks_px: np.ndarray,
                          config: LiftConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Robust depth at each landmark: median of the nearest well-supported cluster in a window.

    Args:
        depth_m: ``(H, W)`` float depth in metres, 0 = hole.
        landmarks_px: ``(N, 2)`` pixel coordinates (x, y); NaN rows are skipped.
        config: window size and cluster rules.

    Returns:
        ``(N,)`` float64 depth (NaN where no cluster qualifies) and ``(N,)`` int support (samples
        in the chosen cluster).
    """
    config = config or LiftConfig()
    depth_m = _check_depth(depth_m)
    landmarks_px = np.asarray(landmarks_px, dtype=np.float64)
    if landmarks_px.ndim != 2 or landmarks_px.shape[1] != 2:
        raise VedError(f"landmarks_px must be (N, 2), got {landmarks_px.shape}")
    height, width = depth_m.shape
    n = landmarks_px.shape[0]
    finite = np.all(np.isfinite(landmarks_px), axis=1)
    centre = np.where(finite[:, None], np.round(landmarks_px), -10_000).astype(np.int64)
    offsets = np.arange(-config.window_radius_px, config.window_radius_px + 1)
    cols = centre[:, 0, None, None] + offsets[None, None, :]          # (N, 1, w)
    rows = centre[:, 1, None, None] + offsets[None, :, None]          # (N, w, 1)
    inside = (cols >= 0) & (cols < width) & (rows >= 0) & (rows < height)
    samples = depth_m[np.clip(rows, 0, height - 1), np.clip(cols, 0, width - 1)].astype(np.float64)
    samples = samples.reshape(n, -1)
    inside = np.broadcast_to(inside, (n, offsets.size, offsets.size)).reshape(n, -1)
    valid = inside & (samples > config.min_depth_m) & (samples < config.max_depth_m)
    ordered = np.sort(np.where(valid, samples, np.inf), axis=1)       # nearest first, holes last
    is_sample = np.isfinite(ordered)
    with np.errstate(invalid="ignore"):
        breaks = np.diff(ordered, axis=1) > config.cluster_gap_m
    cluster = np.concatenate([np.zeros((n, 1), dtype=np.int64), np.cumsum(breaks, axis=1)], axis=1)
    num_samples = ordered.shape[1]
    one_hot = (cluster[:, :, None] == np.arange(num_samples)[None, None, :]) & is_sample[:, :, None]
    counts = one_hot.sum(axis=1)                                      # (N, clusters)
    needed = np.maximum(config.min_cluster_samples,
                        np.ceil(config.min_cluster_fraction * is_sample.sum(axis=1))).astype(np.int64)
    qualifies = counts >= needed[:, None]
    found = qualifies.any(axis=1) & finite
    chosen = np.argmax(qualifies, axis=1)                             # nearest qualifying cluster
    start = np.argmax(cluster == chosen[:, None], axis=1)
    support = counts[np.arange(n), chosen]
    lower = ordered[np.arange(n), np.clip(start + (support - 1) // 2, 0, num_samples - 1)]
    upper = ordered[np.arange(n), np.clip(start + support // 2, 0, num_samples - 1)]
    depth = np.where(found, 0.5 * (lower + upper), np.nan)
    return depth, np.where(found, support, 0)


# --------------------------------------------------------------------------- rigid fitting


def fit_similarity(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None,
                   scale_range: tuple[float, float] | None = (1.0, 1.0)
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted least-squares ``target ~ s * R @ source + t`` (Kabsch / Umeyama).

    Batched: ``source``/``target`` are ``(..., N, 3)``, ``weights`` ``(..., N)``. The scale is
    Umeyama's optimum clipped to ``scale_range``; ``(1, 1)`` gives a rigid fit and ``None`` an
    unclipped one. Returns ``s (...)``, ``R (..., 3, 3)`` with det +1 and ``t (..., 3)``.
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if source.shape != target.shape or source.shape[-1] != 3 or source.ndim < 2:
        raise VedError(f"fit_similarity: source and target must both be (..., N, 3), got {source.shape}, {target.shape}")
    w = np.ones(source.shape[:-1]) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / np.maximum(w.sum(axis=-1, keepdims=True), 1e-12)
    mu_s = np.einsum("...n,...nd->...d", w, source)
    mu_t = np.einsum("...n,...nd->...d", w, target)
    centred_s = source - mu_s[..., None, :]
    cov = np.einsum("...n,...ni,...nj->...ij", w, target - mu_t[..., None, :], centred_s)
    u, singular, vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(u @ vt))
    sign = np.where(sign == 0, 1.0, sign)
    correction = np.ones(cov.shape[:-1])
    correction[..., -1] = sign
    rotation = (u * correction[..., None, :]) @ vt
    variance = np.maximum(np.einsum("...n,...n->...", w, np.sum(centred_s ** 2, axis=-1)), 1e-12)
    scale = np.sum(singular * correction, axis=-1) / variance
    if scale_range is not None:
        scale = np.clip(scale, scale_range[0], scale_range[1])
    translation = mu_t - scale[..., None] * np.einsum("...ij,...j->...i", rotation, mu_s)
    return scale, rotation, translation


def fit_rigid(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation (Kabsch, no scale): ``target ~ R @ source + t``.

    Batched like :func:`fit_similarity`; returns ``R (..., 3, 3)`` with det +1 and ``t (..., 3)``.
    """
    _, rotation, translation = fit_similarity(source, target, weights, scale_range=(1.0, 1.0))
    return rotation, translation


def _transform(scale: np.ndarray | float, rotation: np.ndarray, translation: np.ndarray,
               points: np.ndarray) -> np.ndarray:
    return scale * points @ rotation.T + translation


def robust_rigid_fit(source: np.ndarray, target: np.ndarray, config: LiftConfig | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """Outlier-robust fit of ``source`` onto ``target``: RANSAC on 3-point subsets (MSAC score),
    then re-fits on the inliers. Rigid, or with a scale clipped to ``config.scale_range``.

    Args:
        source: ``(N, 3)`` model points (MediaPipe world landmarks).
        target: ``(N, 3)`` measured points (camera frame), ``N >= 3``.

    Returns:
        ``R (3, 3)``, ``t (3,)``, ``inliers (N,)`` bool, the RMS inlier residual (m) and the scale.
    """
    config = config or LiftConfig()
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if source.shape != target.shape or source.ndim != 2 or source.shape[1] != 3 or source.shape[0] < 3:
        raise VedError(f"robust_rigid_fit: need (N>=3, 3) pairs, got {source.shape}, {target.shape}")
    n = source.shape[0]
    scale_range = config.scale_range if config.estimate_scale else (1.0, 1.0)
    threshold_sq = config.inlier_threshold_m ** 2
    rng = np.random.default_rng(config.seed)
    subsets = np.argsort(rng.random((config.ransac_hypotheses, n)), axis=1)[:, :3]
    scales, rotations, translations = fit_similarity(source[subsets], target[subsets], scale_range=scale_range)
    predicted = scales[:, None, None] * np.einsum("hij,nj->hni", rotations, source) + translations[:, None, :]
    errors_sq = np.sum((predicted - target[None]) ** 2, axis=-1)              # (H, N)
    best = int(np.argmin(np.minimum(errors_sq, threshold_sq).sum(axis=1)))
    inliers = errors_sq[best] < threshold_sq
    scale, rotation, translation = float(scales[best]), rotations[best], translations[best]
    for _ in range(config.refine_iterations):
        if inliers.sum() < 3:
            break
        fitted = fit_similarity(source[inliers], target[inliers], scale_range=scale_range)
        scale, rotation, translation = float(fitted[0]), fitted[1], fitted[2]
        updated = np.sum((_transform(scale, rotation, translation, source) - target) ** 2, axis=1) < threshold_sq
        if np.array_equal(updated, inliers):
            break
        inliers = updated
    errors_sq_final = np.sum((_transform(scale, rotation, translation, source) - target) ** 2, axis=1)
    residual = float(np.sqrt(errors_sq_final[inliers].mean())) if inliers.any() else float("inf")
    return rotation, translation, inliers, residual, scale


# --------------------------------------------------------------------------- lifting


def _empty_result(flag: int) -> LiftResult:
    nan3 = np.full((NUM_LANDMARKS, 3), np.nan)
    return LiftResult(landmarks_cam=nan3.copy(), joints_cam=nan3.copy(), surface_cam=nan3.copy(),
                      measured_cam=nan3.copy(), inliers=np.zeros(NUM_LANDMARKS, dtype=bool),
                      T_cam_hand=np.full((4, 4), np.nan), residual_m=float("nan"), num_inliers=0,
                      flag=int(flag))


def _unit_rays(points: np.ndarray) -> np.ndarray:
    return points / np.linalg.norm(points, axis=-1, keepdims=True)


def _fingertips_kinematically_consistent(measured: np.ndarray, world: np.ndarray, sampled: np.ndarray,
                                         scale: float, config: LiftConfig) -> np.ndarray:
    """``(21,)`` bool, True at fingertips whose measured point keeps the finger's bone length.

    The reference is the fingertip's nearest ancestor on the same finger (DIP, else PIP, else
    MCP) that has a depth sample; the expected length is that span of MediaPipe's world
    landmarks times the fitted scale. Sample-to-sample distances include skin offsets of a few
    mm, well inside the tolerance.
    """
    tips = np.asarray(FINGERTIP_IDS)
    chain = tips[:, None] - np.arange(1, 4)[None, :]                  # (5, 3): DIP, PIP, MCP
    has = sampled[chain]
    first = np.argmax(has, axis=1)
    anchor = chain[np.arange(len(tips)), first]
    usable = sampled[tips] & has.any(axis=1)
    measured_len = np.linalg.norm(measured[tips] - measured[anchor], axis=1)
    model_len = scale * np.linalg.norm(world[tips] - world[anchor], axis=1)
    with np.errstate(invalid="ignore"):
        ok = usable & (np.abs(measured_len - model_len) < config.fingertip_bone_tolerance_m)
    consistent = np.zeros(NUM_LANDMARKS, dtype=bool)
    consistent[tips] = ok
    return consistent


def fingertips_continuous_with_finger(depth_m: np.ndarray, landmarks_px: np.ndarray, measured: np.ndarray,
                                      joint_seen: np.ndarray, config: LiftConfig) -> np.ndarray:
    """``(21,)`` bool, True at fingertips whose depth runs on without a step from their finger's
    seen distal joint (DIP; IP for the thumb) along the segment between their 2-D landmarks.

    Why: a tip sample nearer the camera than the fitted model is usually an occluder, but
    MediaPipe's 3-D tip can be the one that is off (its index tip lay 25-40 mm *behind* a plainly
    visible tip in a third of one benchmark episode's frames, which cost 3 degrees of gripper
    rotation there). The image settles it without the model: on a visible finger the depth along
    DIP -> tip changes smoothly; an object in front of the tip, even one whose surface happens to
    sit a bone length from the DIP, shows as a step where the finger disappears behind it.
    The tip must also be no nearer the camera than its DIP: the question only arises when the
    model puts the tip far *behind* the sample, i.e. the finger points away from the camera, and
    an object touching the fingertip (no step: contact) shows up as a tip sample in front of its
    own DIP. On the benchmark every kept sample of this kind lay 1-6 mm from the true tip, every
    refused one 25-35 mm. ``measured`` are the ``(21, 3)`` landmark samples (NaN = none);
    ``joint_seen`` (``(21,)`` bool) marks joints whose own sample is on the hand; a DIP that is
    not seen gives no evidence (False).
    """
    tips = np.asarray(FINGERTIP_IDS)
    distal = tips - 1
    steps = np.linspace(0.0, 1.0, max(config.continuity_samples, 2))
    points = (landmarks_px[distal, None, :] * (1.0 - steps)[None, :, None]
              + landmarks_px[tips, None, :] * steps[None, :, None])                 # (5, S, 2)
    depth, _ = sample_landmark_depth(depth_m, points.reshape(-1, 2),
                                     replace(config, window_radius_px=min(config.window_radius_px, 1)))
    depth = depth.reshape(len(tips), -1)
    continuous = np.zeros(NUM_LANDMARKS, dtype=bool)
    for f in range(len(tips)):                                                       # five fingers
        profile = depth[f][np.isfinite(depth[f])]
        if profile.size < 2 or not (np.isfinite(depth[f, 0]) and np.isfinite(depth[f, -1])):
            continue
        smooth = np.max(np.abs(np.diff(profile))) <= config.continuity_step_m
        receding = measured[tips[f], 2] >= measured[distal[f], 2]
        continuous[tips[f]] = bool(joint_seen[distal[f]] and smooth and receding)
    return continuous


def thumb_sample_on_other_finger(measured: np.ndarray, config: LiftConfig) -> bool:
    """True when the ``(21, 3)`` samples put the thumb tip on another finger (see ``thumb_on_finger_m``)."""
    distance = np.linalg.norm(measured[list(THUMB_OCCLUDER_LANDMARKS)] - measured[THUMB_TIP], axis=1)
    return bool(np.isfinite(distance).any() and np.nanmin(distance) < config.thumb_on_finger_m)


def _joints_on_rays(pixels: np.ndarray, joints: np.ndarray, K: Iterable[float]) -> np.ndarray:
    """``(21, 3)``: each fitted joint moved onto the camera ray through its ``(21, 2)`` 2-D landmark,
    keeping its depth (the fit's where a pixel is missing).

    Why: the fitted MediaPipe shape misplaces joints by 1-3 cm sideways (its proportions are
    not this hand's), while the 2-D landmarks are within a few pixels; depth is what the fit
    adds. On the synthetic benchmark this cut the median keypoint error from 16 to 13 mm and
    the gripper rotation error (the palm centre sets the approach axis) by a few tenths of a degree.
    """
    good = np.all(np.isfinite(pixels), axis=1) & np.isfinite(joints[:, 2])
    placed = joints.copy()
    placed[good] = backproject(pixels[good], joints[good, 2], K)
    return placed


def _fingertip_points(pixels: np.ndarray, measured: np.ndarray, predicted: np.ndarray,
                      agrees: np.ndarray, on_occluder: np.ndarray, on_seen_finger: np.ndarray,
                      K: Iterable[float], config: LiftConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(F, 3)`` fingertip surface points from ``(F, 2)`` pixels, ``(F, 3)`` samples (NaN = none),
    ``(F, 3)`` fitted-model surface points, ``(F,)`` bool agreement of sample and model,
    ``(F,)`` bool samples known to lie on an occluder and ``(F,)`` bool samples continuous with
    their finger's seen DIP (:func:`fingertips_continuous_with_finger`); also returns which tips
    kept their sample and which were found occluded, both ``(F,)`` bool.

    Why not simply the fit where the sample disagrees: MediaPipe's 3D thumb is centimetres off
    (laterally and in depth) while its 2-D landmark is usually within ~1 cm, and a thumb hidden
    behind the grasped object or the palm gives a sample on the *occluder*, which can even keep
    the thumb's bone length when its IP joint is hidden too. So, along each tip's camera ray:

    - the sample is kept unless it is nearer than the model by more than ``occlusion_margin_m``
      or lies on another finger (``on_occluder``: an occluder), or is farther by more than
      ``max_behind_model_m`` without the bone-length agreement (background);
    - a sample nearer than the model is still kept when it is continuous with its finger's seen
      DIP (``on_seen_finger``, see :func:`fingertips_continuous_with_finger`): then the model,
      not the sample, is off;
    - otherwise the tip is put on the ray through its 2-D landmark at the model's depth, pushed
      behind the occluder (``occluded_tip_gap_m``) when the sample shows one in front.
    """
    depth_gap = measured[:, 2] - predicted[:, 2]
    with np.errstate(invalid="ignore"):
        occluded = np.isfinite(depth_gap) & (((depth_gap < -config.occlusion_margin_m) & ~on_seen_finger) | on_occluder)
        trusted = np.isfinite(depth_gap) & ~occluded & ((depth_gap <= config.max_behind_model_m) | agrees)
    points = np.where(trusted[:, None], measured, _on_ray_behind(pixels, predicted, measured, occluded, K, config))
    return points, trusted, occluded


def _on_ray_behind(pixels: np.ndarray, model: np.ndarray, measured: np.ndarray, occluded: np.ndarray,
                   K: Iterable[float], config: LiftConfig) -> np.ndarray:
    """``(F, 3)``: points on the rays through ``(F, 2)`` pixels at the depth of ``(F, 3)`` model
    points, but at least ``occluded_tip_gap_m`` behind the ``(F, 3)`` samples that are
    ``occluded`` ``(F,)`` (the sample is on an occluder: the hidden tip is behind it); the model
    point where the pixel is missing."""
    with np.errstate(invalid="ignore"):
        depth = np.where(occluded, np.maximum(model[:, 2], measured[:, 2] + config.occluded_tip_gap_m), model[:, 2])
    good_px = np.all(np.isfinite(pixels), axis=1) & np.isfinite(depth)
    on_ray = model.copy()
    on_ray[good_px] = backproject(pixels[good_px], depth[good_px], K)
    return on_ray


def lift_landmarks(landmarks_px: np.ndarray, world_landmarks: np.ndarray, depth_m: np.ndarray,
                   K: Iterable[float], config: LiftConfig | None = None) -> LiftResult:
    """Camera-frame metric 3D hand landmarks for one frame.

    Args:
        landmarks_px: ``(21, 2)`` pixel coordinates (NaN = no hand).
        world_landmarks: ``(21, 3)`` MediaPipe metric world landmarks (hand-centred).
        depth_m: ``(H, W)`` float depth in metres registered to the landmarks' image, 0 = hole.
        K: intrinsics ``(fx, fy, cx, cy)`` of that image.
        config: sampling and fit settings.

    Returns:
        :class:`LiftResult`; flagged ``no_hand``, ``depth_missing`` or ``fit_residual_high`` when
        the frame cannot be trusted (the fit is still reported for inspection in the last case).
    """
    config = config or LiftConfig()
    landmarks_px = np.asarray(landmarks_px, dtype=np.float64)
    world = np.asarray(world_landmarks, dtype=np.float64)
    if landmarks_px.shape != (NUM_LANDMARKS, 2) or world.shape != (NUM_LANDMARKS, 3):
        raise VedError(f"lift_landmarks: landmarks_px (21, 2) and world (21, 3), got "
                       f"{landmarks_px.shape} and {world.shape}")
    depth_m = _check_depth(depth_m)
    check_intrinsics(K)
    usable = np.all(np.isfinite(landmarks_px), axis=1) & np.all(np.isfinite(world), axis=1)
    if not usable.any():
        return _empty_result(FrameFlag.NO_HAND)

    depth, _support = sample_landmark_depth(depth_m, landmarks_px, config)
    sampled = usable & np.isfinite(depth)
    measured = np.full((NUM_LANDMARKS, 3), np.nan)
    measured[sampled] = backproject(landmarks_px[sampled], depth[sampled], K)
    if sampled.sum() < max(config.min_valid_landmarks, 3):
        result = _empty_result(FrameFlag.DEPTH_MISSING)
        result.measured_cam = measured
        return result

    radius = np.asarray(config.joint_radius_m, dtype=np.float64)
    joint_targets = measured[sampled] + radius[sampled, None] * _unit_rays(measured[sampled])
    rotation, translation, inlier_subset, residual, scale = robust_rigid_fit(world[sampled], joint_targets, config)
    inliers = np.zeros(NUM_LANDMARKS, dtype=bool)
    inliers[np.flatnonzero(sampled)[inlier_subset]] = True

    joints = _transform(scale, rotation, translation, world)
    predicted_surface = joints - radius[:, None] * _unit_rays(joints)
    agrees = sampled & (np.linalg.norm(measured - predicted_surface, axis=1) < config.surface_consistency_m)
    agrees |= _fingertips_kinematically_consistent(measured, world, sampled, scale, config)
    surface = np.where(agrees[:, None], measured, predicted_surface)
    landmarks_cam = _joints_on_rays(landmarks_px, joints, K)
    tips = list(FINGERTIP_IDS)
    on_occluder = np.asarray(tips) == THUMB_TIP
    on_occluder &= thumb_sample_on_other_finger(measured, config)
    with np.errstate(invalid="ignore"):
        joint_seen = sampled & (measured[:, 2] - predicted_surface[:, 2] >= -config.occlusion_margin_m)
    on_seen_finger = fingertips_continuous_with_finger(depth_m, landmarks_px, measured, joint_seen, config)
    landmarks_cam[tips], tip_trusted, _ = _fingertip_points(
        landmarks_px[tips], measured[tips], predicted_surface[tips], agrees[tips], on_occluder,
        on_seen_finger[tips], K, config)
    tip_measured = np.zeros(NUM_LANDMARKS, dtype=bool)
    tip_measured[tips] = tip_trusted
    tip_occluded = np.zeros(NUM_LANDMARKS, dtype=bool)
    tip_occluded[tips] = on_occluder

    flag = FrameFlag.OK
    num_inliers = int(inliers.sum())
    if num_inliers < config.min_inliers or residual > config.max_fit_residual_m:
        flag = FrameFlag.FIT_RESIDUAL_HIGH
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, translation
    return LiftResult(landmarks_cam=landmarks_cam, joints_cam=joints, surface_cam=surface,
                      measured_cam=measured, inliers=inliers, T_cam_hand=pose, residual_m=residual,
                      num_inliers=num_inliers, flag=int(flag), scale=scale, tip_measured=tip_measured,
                      tip_occluded=tip_occluded)


def episode_residual_threshold(residuals: np.ndarray, config: LiftConfig) -> float:
    """The fit-residual threshold for one episode: the episode's robust spread, floored at
    ``max_fit_residual_m`` and capped at ``max_fit_residual_cap_m``."""
    finite = np.asarray(residuals, dtype=np.float64)
    finite = finite[np.isfinite(finite)]
    if finite.size < 3:
        return config.max_fit_residual_m
    median = float(np.median(finite))
    spread = 1.4826 * float(np.median(np.abs(finite - median)))
    return float(np.clip(median + config.residual_spread * spread, config.max_fit_residual_m,
                         config.max_fit_residual_cap_m))


def relax_residual_flags(results: list[LiftResult], config: LiftConfig) -> int:
    """Clear ``fit_residual_high`` (in place) on frames whose residual is within the episode's own
    threshold (:func:`episode_residual_threshold`); returns how many were cleared."""
    measured = [r for r in results if np.isfinite(r.residual_m) and r.num_inliers >= config.min_inliers]
    threshold = episode_residual_threshold(np.array([r.residual_m for r in measured]), config)
    cleared = 0
    for result in measured:
        if result.flag & FrameFlag.FIT_RESIDUAL_HIGH and result.residual_m <= threshold:
            result.flag = int(result.flag & ~FrameFlag.FIT_RESIDUAL_HIGH)
            cleared += 1
    if cleared:
        logger.info("lifting: %d frame(s) within this episode's residual threshold %.1f mm kept",
                    cleared, 1000 * threshold)
    return cleared


def _predicted_tip_surface(result: LiftResult, config: LiftConfig) -> np.ndarray:
    """``(F, 3)`` the fitted model's skin points at the fingertips of one frame."""
    tips = list(FINGERTIP_IDS)
    joints = result.joints_cam[tips]
    return joints - np.asarray(config.joint_radius_m)[tips, None] * _unit_rays(joints)


def self_calibrate_hidden_tips(results: list[LiftResult], landmarks_px: np.ndarray, K: Iterable[float],
                               config: LiftConfig) -> int:
    """In place: re-place every fingertip that was not measured, using its depth where it was seen.

    Why: MediaPipe's 3-D error on a finger is mostly a steady shape error (its thumb came out
    1-6 cm too near the camera on the visible frames of the synthetic benchmark), so the model
    alone puts a hidden tip centimetres off in depth. Over the valid frames where a tip *was*
    measured, the depth gap between sample and model (along the camera axis) is known; a hidden
    tip takes the model's depth plus the median gap of the ``tip_offset_frames`` nearest such
    frames, and is put on the ray through its 2-D landmark at that depth (behind an occluder,
    see :func:`_on_ray_behind`). A depth gap, not a 3-D offset in the fitted hand frame: that
    frame wobbles with the fit (scale 0.9-1.1 from frame to frame), the gap did not.
    ``landmarks_px`` is ``(T, 21, 2)``. Returns how many tips moved.
    """
    if config.tip_offset_frames <= 0:
        return 0
    frames = np.flatnonzero([r.valid and np.all(np.isfinite(r.T_cam_hand)) for r in results])
    if frames.size == 0:
        return 0
    tips = np.asarray(FINGERTIP_IDS)
    model = np.stack([_predicted_tip_surface(results[t], config) for t in frames])   # (N, F, 3)
    measured = np.stack([results[t].measured_cam[tips] for t in frames])             # (N, F, 3)
    seen = np.stack([results[t].tip_measured[tips] for t in frames])                 # (N, F)
    on_occluder = np.stack([results[t].tip_occluded[tips] for t in frames])          # (N, F)
    depth_gap = measured[..., 2] - model[..., 2]                                     # (N, F)
    moved = 0
    for f, tip in enumerate(tips):                                                   # five fingertips
        seen_rows = np.flatnonzero(seen[:, f])
        hidden = np.flatnonzero(~seen[:, f])
        if seen_rows.size == 0 or hidden.size == 0:
            continue
        distance = np.abs(frames[hidden][:, None] - frames[seen_rows][None, :])     # (H, S)
        nearest = np.argsort(distance, axis=1, kind="stable")[:, :config.tip_offset_frames]
        corrected = model[hidden, f].copy()
        corrected[:, 2] += np.median(depth_gap[seen_rows][nearest, f], axis=1)
        with np.errstate(invalid="ignore"):
            in_front = on_occluder[hidden, f] | (measured[hidden, f, 2] - corrected[:, 2] < -config.occlusion_margin_m)
        placed = _on_ray_behind(landmarks_px[frames[hidden], tip].astype(np.float64), corrected,
                                measured[hidden, f], in_front, K, config)
        for row, t in enumerate(frames[hidden]):
            results[t].landmarks_cam[tip] = placed[row]
            results[t].surface_cam[tip] = placed[row]
        moved += hidden.size
    return moved


def lift_episode(episode: EpisodeLandmarks, depth_frames: Iterable[np.ndarray], K: Iterable[float],
                 config: LiftConfig | None = None) -> EpisodeLift:
    """:func:`lift_landmarks` over an episode; frames the landmark stage flagged invalid are skipped.

    Args:
        episode: landmarks of ``T`` frames.
        depth_frames: ``T`` depth images ``(H, W)`` in metres (an array ``(T, H, W)`` or any iterable).
        K: intrinsics ``(fx, fy, cx, cy)``.
    """
    config = config or LiftConfig()
    results: list[LiftResult] = []
    for t, depth in enumerate(depth_frames):
        if t >= episode.num_frames:
            raise VedError(f"lift_episode: more depth frames than the {episode.num_frames} landmark frames")
        if not episode.valid[t]:
            results.append(_empty_result(FrameFlag.OK))
            continue
        results.append(lift_landmarks(episode.landmarks_px[t], episode.world_landmarks[t], depth, K, config))
    if len(results) != episode.num_frames:
        raise VedError(f"lift_episode: {len(results)} depth frames for {episode.num_frames} landmark frames")
    relaxed = relax_residual_flags(results, config)
    recalibrated = self_calibrate_hidden_tips(results, episode.landmarks_px, K, config)
    flag = np.array([r.flag for r in results], dtype=np.uint8) | episode.flag.astype(np.uint8)
    lifted = EpisodeLift(
        landmarks_cam=np.stack([r.landmarks_cam for r in results]) if results else np.zeros((0, NUM_LANDMARKS, 3)),
        joints_cam=np.stack([r.joints_cam for r in results]) if results else np.zeros((0, NUM_LANDMARKS, 3)),
        surface_cam=np.stack([r.surface_cam for r in results]) if results else np.zeros((0, NUM_LANDMARKS, 3)),
        measured_cam=np.stack([r.measured_cam for r in results]) if results else np.zeros((0, NUM_LANDMARKS, 3)),
        inliers=np.stack([r.inliers for r in results]) if results else np.zeros((0, NUM_LANDMARKS), dtype=bool),
        T_cam_hand=np.stack([r.T_cam_hand for r in results]) if results else np.zeros((0, 4, 4)),
        residual_m=np.array([r.residual_m for r in results], dtype=np.float64),
        num_inliers=np.array([r.num_inliers for r in results], dtype=np.int64),
        flag=flag,
        valid=np.asarray(is_valid_flag(flag), dtype=bool),
        scale=np.array([r.scale for r in results], dtype=np.float64),
        tip_measured=np.stack([r.tip_measured for r in results]) if results else np.zeros((0, NUM_LANDMARKS), dtype=bool),
    )
    logger.info("lifting: %d frames, %d valid, %d depth_missing, %d fit_residual_high, %d hidden tips self-calibrated",
                lifted.num_frames, int(lifted.valid.sum()),
                int(((flag & FrameFlag.DEPTH_MISSING) > 0).sum()), int(((flag & FrameFlag.FIT_RESIDUAL_HIGH) > 0).sum()), recalibrated)
    return lifted
