"""The gripper's opening axis when a fingertip is hidden: a per-episode palm-frame model fused with the tips.

Why: the opening axis joins the thumb and index tips, 5-9 cm apart, so a few millimetres of tip
error turn the gripper by degrees. A seen tip is a depth sample a few millimetres from the truth;
a tip hidden behind the grasped object is not: MediaPipe still reports its 2-D landmark, but
off by 1-2 cm in a steady direction, and the lift can only put the tip on that ray
(docs/retarget-accuracy.md). What stays visible is the back or front of the palm: the depth
samples at the wrist and the four knuckles (MCP joints). The palm is rigid, and within one
demonstration the thumb-index axis keeps a nearly fixed direction relative to it for a given
grasp width (a pinch opens and closes in one plane of the hand). So, per episode:

1. **Palm frame per frame** (:func:`palm_rotations`): a rigid template of the five palm samples
   (their median shape in a palm frame over the episode, :func:`palm_template`) fitted to each
   frame's samples by weighted Kabsch, with samples far off the template (an object in front
   of a knuckle) dropped. Depth samples, not the fitted MediaPipe model: its joints wobble by
   10-30 degrees of palm orientation from frame to frame, the samples do not.
2. **Opening-axis model** (:func:`fit_opening_model`): on the frames where lifting *measured*
   both tips (its own visibility verdict, ``LiftResult.tip_measured``), the opening axis
   expressed in the palm frame, with the thumb-index width it was seen at. A hidden frame's
   prediction is the kernel-weighted mean of those directions over the seen widths nearest its
   own (a Gaussian in width), rotated back into the camera by the frame's palm rotation. The
   model's own scatter (what is left of the seen frames' spread after their tip noise) is its
   uncertainty.
3. **Fusion** (:func:`refine_tips`): per frame, the measured axis and the model's are averaged on
   the sphere with inverse-variance weights. The measured axis' variance is the two tips'
   position variances (``seen_tip_sigma_m`` or ``hidden_tip_sigma_m``, by lifting's verdict)
   over the squared width, so a frame with both tips seen keeps almost its measurement and a
   frame with the thumb hidden takes mostly the model. The grasp point is re-anchored the same
   way, from each tip along the fused axis, weighted by that tip's variance (with both tips
   seen: exactly their midpoint). The thumb-index distance (the width) is left as measured.

The output are refined thumb and index tips; `gripper_frame_from_landmarks` then builds the frame
from them as documented in docs/conventions.md. No model is fitted (and the tips are returned
unchanged) when an episode has fewer than ``min_seen_frames`` frames with both tips seen.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ved_data.perception.lifting import fit_rigid

logger = logging.getLogger(__name__)

THUMB_TIP = 4
INDEX_TIP = 8
#: Wrist and the four finger knuckles (MCP): the rigid part of the hand, in this order.
PALM_SAMPLE_LANDMARKS = (0, 5, 9, 13, 17)
#: Fewest palm samples that fix a rotation (three non-collinear points).
MIN_PALM_SAMPLES = 3


class OpeningAxisConfig(BaseModel):
    """Settings of the hidden-tip-robust opening axis (recipe section `[frames.opening_axis]`)."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    enabled: bool = True
    """Fuse the tips with the per-episode palm-frame model; False = the tips as lifted."""
    seen_tip_sigma_m: float = Field(default=0.003, gt=0)
    """Position error (m, per axis) of a fingertip lifting measured: a depth sample on the skin
    (2-5 mm from the true tip on the generated bench)."""
    hidden_tip_sigma_m: float = Field(default=0.015, gt=0)
    """Position error (m, per axis) of a hidden fingertip, placed on the ray of a 2-D landmark
    that MediaPipe guesses 10-25 px off behind an occluder (1-2 cm at arm's length)."""
    palm_outlier_m: float = Field(default=0.015, gt=0)
    """A palm sample farther than this from the fitted palm template is dropped (an object in
    front of a knuckle, a sample off the hand's silhouette)."""
    min_seen_frames: int = Field(default=3, ge=1)
    """Fewest frames with both tips measured (and a palm frame) to fit the episode's model."""
    width_bandwidth_m: float = Field(default=0.015, gt=0)
    """Gaussian kernel width (m) over the thumb-index width: the model predicts the axis from the
    seen frames of similar grasp width (the axis turns a little in the hand as it closes)."""
    model_sigma_floor_deg: float = Field(default=2.0, gt=0)
    """Smallest angular uncertainty (deg, per axis) granted to the model, so that a few
    consistent seen frames cannot make it overrule a measured axis entirely."""
    outlier_sigmas: float = Field(default=3.0, gt=0)
    """Seen frames whose axis departs from the episode's mean by more than this many RMS
    residuals do not enter the model (a tip lifting wrongly kept)."""


@dataclass(frozen=True)
class OpeningAxisModel:
    """The episode's opening axis in the palm frame, as seen at each width.

    directions: (N, 3) unit opening axes of the seen frames, in the palm frame.
    widths: (N,) their thumb-index widths (m).
    sigma_rad: angular uncertainty (per axis) of a prediction.
    bandwidth_m: Gaussian kernel width over the width.
    """

    directions: np.ndarray
    widths: np.ndarray
    sigma_rad: float
    bandwidth_m: float

    def predict(self, palm_rotation: np.ndarray, width: np.ndarray) -> np.ndarray:
        """(T, 3) unit opening axes in the camera frame for (T, 3, 3) palm rotations and (T,) widths;
        NaN where the palm rotation or the width is missing."""
        gap = (np.nan_to_num(width, nan=0.0)[:, None] - self.widths[None, :]) / self.bandwidth_m
        log_weight = -0.5 * gap**2
        weight = np.exp(log_weight - log_weight.max(axis=1, keepdims=True))         # (T, N), stable
        local = _unit(weight @ self.directions)
        predicted = np.einsum("tij,tj->ti", palm_rotation, local)
        predicted[~np.isfinite(width)] = np.nan
        return predicted


@dataclass(frozen=True)
class RefinedTips:
    """Output of :func:`refine_tips`.

    thumb, index: (T, 3) tip points whose difference is the fused opening axis times the measured width.
    model_used: (T,) bool, the palm-frame model took part in the frame's axis.
    axis_change_deg: (T,) angle between the measured and the fused axis (0 where unchanged).
    """

    thumb: np.ndarray
    index: np.ndarray
    model_used: np.ndarray
    axis_change_deg: np.ndarray


def _unit(vectors: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)


def _palm_axes(points: np.ndarray) -> np.ndarray:
    """(T, 3, 3) palm frames from (T, 5, 3) palm points (wrist, index, middle, ring, pinky MCP):
    columns = wrist -> middle knuckle, the in-plane normal to it, and the palm normal."""
    along = _unit(points[:, 2] - points[:, 0])
    normal = _unit(np.cross(points[:, 1] - points[:, 4], along))
    return np.stack([along, np.cross(normal, along), normal], axis=-1)


def palm_template(palm_points: np.ndarray) -> np.ndarray | None:
    """(5, 3) the episode's palm shape, centred, from (T, 5, 3) palm samples (NaN = missing): the
    median over the frames where all five were sampled, each expressed in its own palm frame.
    None when no frame has all five."""
    complete = np.all(np.isfinite(palm_points), axis=(1, 2))
    if not complete.any():
        return None
    points = palm_points[complete]
    centred = points - points.mean(axis=1, keepdims=True)
    local = np.einsum("tji,tkj->tki", _palm_axes(points), centred)                  # R^T (p - c)
    template = np.median(local, axis=0)
    template = template - template.mean(axis=0)
    return None if not np.all(np.isfinite(template)) else template


def palm_rotations(palm_points: np.ndarray, template: np.ndarray, outlier_m: float) -> np.ndarray:
    """(T, 3, 3) rotation of the palm template onto each frame's (T, 5, 3) samples (NaN = missing).

    Robust to one bad sample (an object in front of a knuckle): the template is fitted (weighted
    Kabsch) to all samples and to every leave-one-out subset; the hypothesis under which most
    samples lie within `outlier_m` wins (ties: the smaller summed residual), and the final fit
    uses those samples. NaN where fewer than three samples remain.
    """
    n, k = palm_points.shape[:2]
    present = np.all(np.isfinite(palm_points), axis=2)                               # (T, K)
    target = np.where(present[..., None], palm_points, 0.0)
    hypotheses = np.concatenate([np.ones((1, k), dtype=bool), ~np.eye(k, dtype=bool)])  # all, all but one
    subset = present[:, None, :] & hypotheses[None]                                   # (T, H, K)
    h = hypotheses.shape[0]
    source = np.broadcast_to(template, (n, h, k, 3))
    rotation, translation = fit_rigid(source, np.broadcast_to(target[:, None], (n, h, k, 3)), subset + 1e-12)
    moved = np.einsum("thij,thkj->thki", rotation, source) + translation[..., None, :]
    residual = np.linalg.norm(moved - target[:, None], axis=-1)                       # (T, H, K)
    inlier = present[:, None, :] & (residual <= outlier_m)
    fits = subset.sum(axis=2) >= MIN_PALM_SAMPLES
    score = np.where(fits, inlier.sum(axis=2) - np.where(inlier, residual, 0.0).sum(axis=2) / (k * outlier_m), -np.inf)
    best = np.argmax(score, axis=1)
    kept = inlier[np.arange(n), best]
    final, _ = fit_rigid(template[None].repeat(n, axis=0), target, kept + 1e-12)
    final = final.copy()
    final[kept.sum(axis=1) < MIN_PALM_SAMPLES] = np.nan
    return final


def fit_opening_model(palm_rotation: np.ndarray, axis: np.ndarray, width: np.ndarray, seen: np.ndarray,
                      config: OpeningAxisConfig) -> OpeningAxisModel | None:
    """The episode's :class:`OpeningAxisModel` from the frames `seen` (T,) bool where both tips were
    measured; `axis` (T, 3) unit measured opening axes, `width` (T,) their widths (m). None when
    fewer than `min_seen_frames` usable frames."""
    usable = seen & np.all(np.isfinite(palm_rotation), axis=(1, 2)) & np.all(np.isfinite(axis), axis=1)
    usable &= np.isfinite(width) & (width > 0)
    if usable.sum() < config.min_seen_frames:
        return None
    local = np.einsum("tji,tj->ti", palm_rotation[usable], axis[usable])              # R^T x
    mean = _unit(local.mean(axis=0))
    residual = np.arccos(np.clip(local @ mean, -1.0, 1.0))
    rms = np.sqrt(np.mean(residual**2))
    inlier = residual <= config.outlier_sigmas * rms if rms > 0 else np.ones_like(residual, dtype=bool)
    if inlier.sum() < config.min_seen_frames:
        return None
    local, widths, residual = local[inlier], width[usable][inlier], residual[inlier]
    # Angle magnitudes of a 2-D isotropic error: E[angle^2] = 2 sigma^2. Subtract the seen tips'
    # own share to leave the model's (palm-frame noise and the hand's real variation).
    tip_share = 2 * config.seen_tip_sigma_m**2 / widths**2
    model_var = 0.5 * np.mean(residual**2) - np.mean(tip_share)
    sigma = float(np.sqrt(max(model_var, np.radians(config.model_sigma_floor_deg) ** 2)))
    return OpeningAxisModel(directions=local, widths=widths, sigma_rad=sigma, bandwidth_m=config.width_bandwidth_m)


def refine_tips(thumb: np.ndarray, index: np.ndarray, thumb_seen: np.ndarray, index_seen: np.ndarray,
                palm_points: np.ndarray, config: OpeningAxisConfig | None = None) -> RefinedTips:
    """Thumb and index tips of one episode with the opening axis fused with the palm-frame model.

    thumb, index: (T, 3) lifted tip points (NaN on frames without a hand); thumb_seen,
    index_seen: (T,) bool, lifting measured that tip (its depth sample is the tip); palm_points:
    (T, 5, 3) depth samples at the wrist and the four knuckles (NaN = no sample). See the module
    docstring for the estimator; unchanged tips where no model or palm frame is available.
    """
    config = config or OpeningAxisConfig()
    thumb = np.asarray(thumb, dtype=np.float64)
    index = np.asarray(index, dtype=np.float64)
    palm_points = np.asarray(palm_points, dtype=np.float64)
    n = thumb.shape[0]
    if thumb.shape != (n, 3) or index.shape != (n, 3) or palm_points.shape != (n, len(PALM_SAMPLE_LANDMARKS), 3):
        raise ValueError(f"refine_tips: thumb, index (T, 3) and palm_points (T, 5, 3), got "
                         f"{thumb.shape}, {index.shape}, {palm_points.shape}")
    unchanged = RefinedTips(thumb=thumb.copy(), index=index.copy(), model_used=np.zeros(n, dtype=bool),
                            axis_change_deg=np.zeros(n))
    if not config.enabled or n == 0:
        return unchanged
    template = palm_template(palm_points)
    if template is None:
        return unchanged
    rotation = palm_rotations(palm_points, template, config.palm_outlier_m)
    opening = index - thumb
    width = np.linalg.norm(opening, axis=1)
    axis = _unit(opening)
    seen = np.asarray(thumb_seen, dtype=bool) & np.asarray(index_seen, dtype=bool)
    model = fit_opening_model(rotation, axis, width, seen, config)
    if model is None:
        logger.info("opening axis: too few frames with both tips seen (%d); tips kept as lifted", int(seen.sum()))
        return unchanged

    var_thumb = np.where(thumb_seen, config.seen_tip_sigma_m, config.hidden_tip_sigma_m) ** 2
    var_index = np.where(index_seen, config.seen_tip_sigma_m, config.hidden_tip_sigma_m) ** 2
    predicted = model.predict(rotation, width)
    with np.errstate(invalid="ignore", divide="ignore"):
        measured_var = (var_thumb + var_index) / width**2                            # rad^2 per axis
        # A model more than 90 degrees off is a swapped thumb/index, which filtering handles.
        use = np.all(np.isfinite(predicted), axis=1) & np.isfinite(measured_var) & (np.sum(predicted * axis, axis=1) > 0)
    fused = axis.copy()
    fused[use] = _unit(axis[use] / measured_var[use, None] + predicted[use] / model.sigma_rad**2)
    # Re-anchor the grasp point along the fused axis from each tip, weighted by the tip's variance.
    from_thumb = thumb + 0.5 * width[:, None] * fused
    from_index = index - 0.5 * width[:, None] * fused
    centre = (from_thumb / var_thumb[:, None] + from_index / var_index[:, None]) / (1 / var_thumb + 1 / var_index)[:, None]
    refined_thumb = np.where(use[:, None], centre - 0.5 * width[:, None] * fused, thumb)
    refined_index = np.where(use[:, None], centre + 0.5 * width[:, None] * fused, index)
    change = np.zeros(n)
    change[use] = np.degrees(np.arccos(np.clip(np.sum(fused[use] * axis[use], axis=1), -1.0, 1.0)))
    logger.info("opening axis: model from %d seen frames (sigma %.1f deg); fused on %d of %d frames, "
                "median change %.1f deg where a tip was hidden", len(model.widths), np.degrees(model.sigma_rad),
                int(use.sum()), n, float(np.median(change[use & ~seen])) if np.any(use & ~seen) else 0.0)
    return RefinedTips(thumb=refined_thumb, index=refined_index, model_used=use, axis_change_deg=change)
