"""Temporal filtering and orientation regularization of gripper trajectories on SE(3).

Why: per-frame gripper frames from hand landmarks jitter (millimetre landmark noise becomes
degrees of orientation noise when the fingertips are close), occasionally jump (a tracking
glitch), drop out (occlusion) and flip by ~180° about the approach axis (thumb and index
swapped). The paper post-processes retargeted actions with "temporal filtering and orientation
regularization"; this module is that step, in a fixed order:

1. **flip correction** — when the opening axis x reverses relative to the previous usable
   frame while the approach axis z stays put, the frame is rotated by pi about z (x, y -> -x, -y).
   Flip parity accumulates along runs of coherent frames; noisy stretches (a wandering x) do
   not propagate it (see `_detect_flips`); the orientation held by the majority of frames is
   taken as the right one.
2. **outlier rejection** — greedy: repeatedly reject the usable frame that most violates the
   velocity or acceleration limits (linear and angular), until none does. The acceleration
   test compares a frame with the line (slerp for rotations) through its two neighbours;
   a deviation e at time gaps (h1, h2) implies an acceleration 2e / (h1 h2). A floor on the
   deviation (`min_outlier_distance`, `min_outlier_angle`) keeps landmark noise at high fps
   from counting as acceleration. The velocity test flags spikes (too fast towards *and*
   away from a frame; single-sided at episode ends).
3. **gap filling** — interior gaps of at most `max_gap_frames` frames (invalid or rejected) are
   filled by linear interpolation of position and width and slerp of orientation, flagged
   `filled`. Longer gaps break the episode into spans; `long_gap = "trim"` keeps the longest
   span, `"split"` keeps every span of at least `min_span_frames`. Frames before the first and
   after the last usable frame are never extrapolated.
4. **smoothing** — per span, a local least-squares polynomial (order `pose_order`, 2 by
   default: a Savitzky-Golay filter) over a window of `2 * half_window + 1` frames, evaluated
   at the frame itself. Centred in the interior (zero lag), shifted to one side at the span
   ends, so it is exact on constant and constant-velocity (order 2: constant-acceleration)
   trajectories everywhere. Order 2 because hand motion at 10 fps changes speed within a few
   frames: a local line rounds those corners off by centimetres, a local parabola follows
   them. The window is set in frames (`pose_half_window`) or, for recipes shared across frame
   rates, in seconds (`pose_half_window_s`, converted with the episode fps). Rotations are smoothed in the tangent space: the log map of `R_ref^T R_i`
   over the window is fitted by the same polynomial and mapped back by the exponential,
   iterated with the estimate as the new reference; this is exact on constant angular
   velocity (body or space frame) and never touches Euler angles.

Frames outside the kept spans get all-NaN poses and widths, and `keep = False`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ved_data.geometry.rotations import (
    axis_angle_to_matrix,
    geodesic_angle,
    make_pose,
    matrix_to_axis_angle,
    matrix_to_quat,
    quat_to_matrix,
    rotation_from_6d,
    rotation_to_6d,
    slerp,
)

logger = logging.getLogger(__name__)

# Limits that catch tracking glitches without touching human motion: a fast human reach peaks
# around 2 m/s and 1-2 g; wrist rotation around 10-15 rad/s.
DEFAULT_MAX_LINEAR_SPEED = 3.0  # m/s
DEFAULT_MAX_LINEAR_ACCELERATION = 50.0  # m/s^2
DEFAULT_MAX_ANGULAR_SPEED = 25.0  # rad/s
DEFAULT_MAX_ANGULAR_ACCELERATION = 800.0  # rad/s^2
# A frame is an outlier only if it also departs from its neighbours' line by this much: a few
# times the noise of depth-lifted landmarks (mm) and of the thumb-index axis (degrees).
DEFAULT_MIN_OUTLIER_DISTANCE = 0.015  # m
DEFAULT_MIN_OUTLIER_ANGLE = 0.5  # rad
DEFAULT_MAX_GAP_FRAMES = 5
DEFAULT_MIN_SPAN_FRAMES = 5
# Smoother half windows and orders. Position: a local parabola over 0.2 s (2 frames at 10 fps,
# where a hand reach changes speed within a few frames; 6 at 30 fps). Rotation: a local line
# over 0.1 s (3 frames at 30 fps; the 2-frame floor at 10 fps) - the thumb-index axis is the
# noisiest part, its error is mostly a slow bias (a hidden thumb) that a parabola's noisier
# one-sided end fits amplify, and a bad stretch (tips nearly touching) must not leak far into
# its neighbours.
DEFAULT_POSE_HALF_WINDOW = 3
DEFAULT_POSE_HALF_WINDOW_S = 0.2
DEFAULT_ROTATION_HALF_WINDOW_S = 0.1
DEFAULT_ROTATION_ORDER = 1
# Windows given in seconds are rounded to frames and at least this many (a line or parabola
# through fewer than 5 frames averages almost nothing).
MIN_HALF_WINDOW_FROM_SECONDS = 2
DEFAULT_WIDTH_HALF_WINDOW = 2
DEFAULT_SMOOTHING_ORDER = 2
# Rounding of violation scores before tie-breaking (see `_reject_outliers`).
_SCORE_DECIMALS = 6
# Pi rotation about the approach axis z: what swapping thumb and index does to the frame.
_FLIP_ABOUT_Z = np.diag([-1.0, -1.0, 1.0])


class FilterConfig(BaseModel):
    """Settings of trajectory filtering (recipe section `[filter]`); limits are per second at the episode fps."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    max_linear_speed: float = Field(default=DEFAULT_MAX_LINEAR_SPEED, gt=0)
    """Speed (m/s) of the gripper origin above which a spike frame is rejected."""
    max_linear_acceleration: float = Field(default=DEFAULT_MAX_LINEAR_ACCELERATION, gt=0)
    """Acceleration (m/s²) of the gripper origin above which a frame is rejected."""
    max_angular_speed: float = Field(default=DEFAULT_MAX_ANGULAR_SPEED, gt=0)
    """Angular speed (rad/s) above which a spike frame is rejected."""
    max_angular_acceleration: float = Field(default=DEFAULT_MAX_ANGULAR_ACCELERATION, gt=0)
    """Angular acceleration (rad/s²) above which a frame is rejected."""
    min_outlier_distance: float = Field(default=DEFAULT_MIN_OUTLIER_DISTANCE, ge=0)
    """Deviation (m) from the neighbours' line below which a frame is never an acceleration outlier."""
    min_outlier_angle: float = Field(default=DEFAULT_MIN_OUTLIER_ANGLE, ge=0)
    """Deviation (rad) from the neighbours' slerp below which a frame is never an acceleration outlier."""
    max_rejected_fraction: float = Field(default=0.3, gt=0, le=1)
    """Stop rejecting once this fraction of the usable frames is rejected (then the data, not a glitch, is bad)."""
    max_gap_frames: int = Field(default=DEFAULT_MAX_GAP_FRAMES, ge=0)
    """Longest run of missing/rejected frames that is interpolated; longer runs split the episode."""
    long_gap: Literal["trim", "split"] = "trim"
    """At a longer gap: keep only the longest span ("trim") or every span ("split")."""
    min_span_frames: int = Field(default=DEFAULT_MIN_SPAN_FRAMES, ge=1)
    """Spans shorter than this are dropped (too short to smooth or to learn from)."""
    correct_flips: bool = True
    """Undo ~180° flips about the approach axis (thumb/index swaps)."""
    flip_min_angle_deg: float = Field(default=120.0, gt=90, le=180)
    """The opening axis must turn by more than this (deg) between usable frames to count as a flip."""
    flip_max_approach_change_deg: float = Field(default=60.0, gt=0, le=180)
    """...while the approach axis turns by less than this (deg)."""
    flip_stable_angle_deg: float = Field(default=20.0, gt=0, lt=90)
    """Consecutive frames whose opening axes differ by more than this (deg, up to sign) are not
    linked for flip tracking (see `_detect_flips`)."""
    flip_min_run_frames: int = Field(default=5, ge=1)
    """Runs of linked frames at least this long are trusted as orientation references."""
    pose_half_window: int = Field(default=DEFAULT_POSE_HALF_WINDOW, ge=0)
    """Half window (frames) of the position and rotation smoother when `pose_half_window_s` is
    None (and of the rotation one when `rotation_half_window` is None); 0 disables smoothing."""
    pose_half_window_s: float | None = Field(default=DEFAULT_POSE_HALF_WINDOW_S, ge=0)
    """Half window in seconds (rounded to frames at the episode fps), so that one recipe follows
    the same motion at any frame rate; overrides `pose_half_window` when set."""
    pose_order: Literal[1, 2] = DEFAULT_SMOOTHING_ORDER
    """Polynomial order of the pose smoother (1 = local line, 2 = local parabola)."""
    rotation_half_window_s: float | None = Field(default=DEFAULT_ROTATION_HALF_WINDOW_S, ge=0)
    """Half window (s) of the rotation smoother (orientation from landmarks is far noisier than
    position); None = `rotation_half_window`."""
    rotation_half_window: int | None = Field(default=None, ge=0)
    """Half window (frames) of the rotation smoother when `rotation_half_window_s` is None;
    None = the position's."""
    rotation_order: Literal[1, 2] | None = DEFAULT_ROTATION_ORDER
    """Polynomial order of the rotation smoother; None = `pose_order`."""
    width_half_window: int = Field(default=DEFAULT_WIDTH_HALF_WINDOW, ge=0)
    """Half window (frames) of the width smoother (smaller, to keep grasp timing sharp)."""
    width_half_window_s: float | None = Field(default=None, ge=0)
    """Half window in seconds instead; overrides `width_half_window` when set."""
    width_order: Literal[1, 2] = DEFAULT_SMOOTHING_ORDER
    """Polynomial order of the width smoother."""

    def half_windows(self, fps: float) -> tuple[int, int, int]:
        """(position, rotation, width) half windows in frames at `fps`: seconds settings rounded
        (at least `MIN_HALF_WINDOW_FROM_SECONDS`), else the frame settings."""
        def frames(seconds: float | None, fallback: int) -> int:
            if seconds is None:
                return fallback
            return max(MIN_HALF_WINDOW_FROM_SECONDS, int(round(seconds * fps))) if seconds > 0 else 0
        pose = frames(self.pose_half_window_s, self.pose_half_window)
        rotation = frames(self.rotation_half_window_s, pose if self.rotation_half_window is None else self.rotation_half_window)
        width = frames(self.width_half_window_s, self.width_half_window)
        return pose, rotation, width
    rotation_iterations: int = Field(default=2, ge=1)
    """Re-linearizations of the tangent-space rotation fit around the current estimate."""


@dataclass
class FilteredTrajectory:
    """Output of `filter_trajectory`; all arrays have the input's length T.

    T_cam_gripper: (T, 4, 4) float64, filtered; all-NaN where `keep` is False.
    width: (T,) float64, filtered; NaN where `keep` is False.
    keep: (T,) bool, frame lies in a kept span.
    spans: kept spans as half-open (start, stop) frame ranges, in order.
    filled: (T,) bool, frame was interpolated over a short gap.
    rejected: (T,) bool, frame was valid on input but rejected as an outlier.
    flipped: (T,) bool, frame's orientation was rotated by pi about z (flip correction).
    stats: counters: input_frames, invalid_input, flips_corrected, rejected_outliers,
        filled_gaps, filled_frames, dropped_frames, spans.
    """

    T_cam_gripper: np.ndarray
    width: np.ndarray
    keep: np.ndarray
    spans: list[tuple[int, int]]
    filled: np.ndarray
    rejected: np.ndarray
    flipped: np.ndarray
    stats: dict[str, int] = field(default_factory=dict)


def filter_trajectory(
    T_cam_gripper: np.ndarray,
    width: np.ndarray,
    valid: np.ndarray,
    fps: float,
    config: FilterConfig | None = None,
) -> FilteredTrajectory:
    """Flip-correct, de-outlier, gap-fill, split/trim and smooth a gripper trajectory.

    T_cam_gripper: (T, 4, 4) gripper poses (invalid frames may hold anything, e.g. NaN);
    width: (T,) gripper widths (m, already mapped); valid: (T,) bool; fps: frames per second.
    Frames marked valid but holding non-finite values are treated as invalid.
    """
    T_cam_gripper = np.asarray(T_cam_gripper, dtype=np.float64)
    width = np.asarray(width, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if T_cam_gripper.ndim != 3 or T_cam_gripper.shape[1:] != (4, 4):
        raise ValueError(f"filter_trajectory: expected T_cam_gripper (T, 4, 4), got {T_cam_gripper.shape}")
    n = T_cam_gripper.shape[0]
    if width.shape != (n,) or valid.shape != (n,):
        raise ValueError(f"filter_trajectory: expected width and valid of shape ({n},), got {width.shape}, {valid.shape}")
    if not fps > 0:
        raise ValueError(f"filter_trajectory: fps must be positive, got {fps}")
    config = config or FilterConfig()

    finite = np.all(np.isfinite(T_cam_gripper), axis=(1, 2)) & np.isfinite(width)
    if np.any(valid & ~finite):
        logger.warning("filter_trajectory: %d frames marked valid hold NaN/inf; treated as invalid",
                       int(np.count_nonzero(valid & ~finite)))
    usable = valid & finite

    positions = np.where(usable[:, None], T_cam_gripper[:, :3, 3], 0.0)
    rotations = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    rotations[usable] = rotation_from_6d(rotation_to_6d(T_cam_gripper[usable, :3, :3]))
    widths = np.where(usable, width, 0.0)

    flipped = np.zeros(n, dtype=bool)
    if config.correct_flips:
        flipped = _detect_flips(rotations, usable, config)
        rotations[flipped] = rotations[flipped] @ _FLIP_ABOUT_Z

    rejected = _reject_outliers(positions, rotations, usable, fps, config)
    usable &= ~rejected

    filled, prev_idx, next_idx = _short_gaps(usable, config.max_gap_frames)
    _fill_gaps(positions, rotations, widths, filled, prev_idx, next_idx)
    spans = _kept_spans(usable | filled, config)

    keep = np.zeros(n, dtype=bool)
    out_T = np.full((n, 4, 4), np.nan)
    out_width = np.full(n, np.nan)
    pose_half, rotation_half, width_half = config.half_windows(fps)
    rotation_order = config.pose_order if config.rotation_order is None else config.rotation_order
    for start, stop in spans:
        keep[start:stop] = True
        p = _local_polynomial(positions[start:stop], pose_half, config.pose_order)
        R = _smooth_rotations(rotations[start:stop], rotation_half, rotation_order, config.rotation_iterations)
        w = widths[start:stop]
        w_smooth = np.clip(_local_polynomial(w[:, None], width_half, config.width_order)[:, 0], w.min(), w.max())
        out_T[start:stop] = make_pose(R, p)
        out_width[start:stop] = w_smooth

    gap_starts = filled & ~np.concatenate([[False], filled[:-1]])
    stats = {
        "input_frames": n,
        "invalid_input": int(np.count_nonzero(~(valid & finite))),
        "flips_corrected": int(np.count_nonzero(flipped & keep)),
        "rejected_outliers": int(np.count_nonzero(rejected)),
        "filled_gaps": int(np.count_nonzero(gap_starts & keep)),
        "filled_frames": int(np.count_nonzero(filled & keep)),
        "dropped_frames": int(n - np.count_nonzero(keep)),
        "spans": len(spans),
    }
    if not spans:
        logger.warning("filter_trajectory: no span of at least %d usable frames; nothing kept", config.min_span_frames)
    logger.debug("filter_trajectory: %s", stats)
    return FilteredTrajectory(
        T_cam_gripper=out_T, width=out_width, keep=keep, spans=spans,
        filled=filled & keep, rejected=rejected, flipped=flipped & keep, stats=stats,
    )


# --------------------------------------------------------------------------- 1. flips


def _detect_flips(rotations: np.ndarray, usable: np.ndarray, config: FilterConfig) -> np.ndarray:
    """(T,) bool: usable frames whose orientation is flipped by pi about z w.r.t. the majority.

    Consecutive usable frames are *linked* when their opening axes agree up to sign (within
    `flip_stable_angle_deg`) and their approach axes agree: a thumb/index swap keeps the link
    (x -> -x), a wandering axis (fingertips nearly touching) breaks it. Inside a run of linked
    frames the flip parity is exact (x reverses or it does not). Runs of at least
    `flip_min_run_frames` are reliable and are chained to each other by the nearer sign; frames
    of shorter runs (noise) are each compared with the last reliable frame before them. This
    keeps a noisy stretch from toggling the parity of everything after it.
    """
    flipped = np.zeros(rotations.shape[0], dtype=bool)
    idx = np.flatnonzero(usable)
    k = idx.size
    if k < 2:
        return flipped
    cos_flip = np.cos(np.radians(config.flip_min_angle_deg))
    cos_keep_z = np.cos(np.radians(config.flip_max_approach_change_deg))
    x_axis, z_axis = rotations[idx, :, 0], rotations[idx, :, 2]

    x_dot = np.sum(x_axis[1:] * x_axis[:-1], axis=1)
    z_dot = np.sum(z_axis[1:] * z_axis[:-1], axis=1)
    linked = (np.abs(x_dot) > np.cos(np.radians(config.flip_stable_angle_deg))) & (z_dot > cos_keep_z)
    run_id = np.concatenate([[0], np.cumsum(~linked)])
    reversal = np.concatenate([[0], np.cumsum(linked & (x_dot < 0))])
    run_starts = np.flatnonzero(np.diff(np.concatenate([[-1], run_id])))
    parity = ((reversal - reversal[run_starts][run_id]) % 2).astype(bool)  # within each run

    run_length = np.bincount(run_id)
    reliable_runs = np.flatnonzero(run_length >= config.flip_min_run_frames)
    if reliable_runs.size == 0:
        reliable_runs = np.array([int(np.argmax(run_length))])
    previous_end = None
    for run in reliable_runs:  # chain reliable runs by the nearer sign (a handful of runs)
        members = run_id == run
        first = int(np.flatnonzero(members)[0])
        if previous_end is not None:
            ref_x = -x_axis[previous_end] if parity[previous_end] else x_axis[previous_end]
            own_x = -x_axis[first] if parity[first] else x_axis[first]
            if np.dot(ref_x, own_x) < 0 and np.dot(z_axis[previous_end], z_axis[first]) > cos_keep_z:
                parity[members] = ~parity[members]
        previous_end = int(np.flatnonzero(members)[-1])
    reliable = np.isin(run_id, reliable_runs)
    if 2 * np.count_nonzero(parity & reliable) > np.count_nonzero(reliable):
        parity[reliable] = ~parity[reliable]

    # every other frame: compared with the last reliable frame at or before it (the first one if none)
    rank = np.maximum(np.cumsum(reliable) - 1, 0)
    ref_frames = np.flatnonzero(reliable)[rank]
    ref_x = np.where(parity[ref_frames, None], -x_axis[ref_frames], x_axis[ref_frames])
    relative = (np.sum(x_axis * ref_x, axis=1) < cos_flip) & (np.sum(z_axis * z_axis[ref_frames], axis=1) > cos_keep_z)
    flipped[idx] = np.where(reliable, parity, relative)
    return flipped


# --------------------------------------------------------------------------- 2. outliers


def _reject_outliers(
    positions: np.ndarray, rotations: np.ndarray, usable: np.ndarray, fps: float, config: FilterConfig
) -> np.ndarray:
    """(T,) bool: usable frames rejected, worst first, until no frame violates the limits.

    Ties (a spike next to an episode end makes both frames look equally bad) are broken by the
    sum of all violation ratios, then in favour of rejecting the interior frame.
    """
    rejected = np.zeros(positions.shape[0], dtype=bool)
    idx = np.flatnonzero(usable)
    budget = int(np.floor(config.max_rejected_fraction * idx.size))
    while idx.size >= 3 and np.count_nonzero(rejected) < budget:
        worst_ratio, total_ratio = _violation_ratios(positions[idx], rotations[idx], idx / fps, config)
        interior = np.ones(idx.size)
        interior[[0, -1]] = 0.0
        order = np.lexsort((interior, np.round(total_ratio, _SCORE_DECIMALS), np.round(worst_ratio, _SCORE_DECIMALS)))
        worst = order[-1]
        if worst_ratio[worst] <= 1.0:
            break
        rejected[idx[worst]] = True
        idx = np.delete(idx, worst)
    if idx.size >= 3 and np.count_nonzero(rejected) >= budget > 0:
        logger.warning("filter_trajectory: outlier budget (%.0f%% of frames) exhausted; limits may be too tight",
                       100 * config.max_rejected_fraction)
    return rejected


def _violation_ratios(
    p: np.ndarray, R: np.ndarray, t: np.ndarray, config: FilterConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame (max, sum) of limit ratios (>1 = violation) for k >= 3 frames `p (k,3)`, `R (k,3,3)`, times `t (k,)`.

    Each frame is predicted from two neighbours (both sides in the interior; the next two at
    the start, the previous two at the end) by linear interpolation/extrapolation; the
    deviation bound is 0.5 * a_max * |t - t_a| * |t - t_b| (a parabola's gap to its chord),
    floored by the noise allowance (doubled at the ends, where extrapolation doubles noise).
    """
    k = t.size
    i = np.arange(k)
    a = np.clip(i - 1, 0, k - 3)
    a[0], a[-1] = 1, k - 3
    b = a + 1
    b[1:-1] = i[1:-1] + 1
    a[1:-1] = i[1:-1] - 1
    s = (t - t[a]) / (t[b] - t[a])  # interpolation (0..1) inside, extrapolation at the ends
    gap = np.abs(t - t[a]) * np.abs(t - t[b])
    floor_scale = np.ones(k)
    floor_scale[[0, -1]] = 2.0

    p_hat = p[a] + s[:, None] * (p[b] - p[a])
    lin_dev = np.linalg.norm(p - p_hat, axis=1)
    lin_acc = lin_dev / np.maximum(0.5 * config.max_linear_acceleration * gap, config.min_outlier_distance * floor_scale)

    rel = matrix_to_axis_angle(np.swapaxes(R[a], 1, 2) @ R[b])
    R_hat = R[a] @ axis_angle_to_matrix(rel * s[:, None])
    rot_dev = geodesic_angle(R, R_hat)
    rot_acc = rot_dev / np.maximum(0.5 * config.max_angular_acceleration * gap, config.min_outlier_angle * floor_scale)

    dt = np.diff(t)
    step_lin = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
    step_rot = geodesic_angle(R[:-1], R[1:]) / dt
    lin_vel = _spike_speed(step_lin) / config.max_linear_speed
    rot_vel = _spike_speed(step_rot) / config.max_angular_speed

    ratios = np.stack([lin_acc, rot_acc, lin_vel, rot_vel])
    return ratios.max(axis=0), ratios.sum(axis=0)


def _spike_speed(step_speed: np.ndarray) -> np.ndarray:
    """(k,) speed *into and out of* each frame (the smaller of the two; one-sided at the ends), from (k-1,) step speeds."""
    inf = np.array([np.inf])
    return np.minimum(np.concatenate([inf, step_speed]), np.concatenate([step_speed, inf]))


# --------------------------------------------------------------------------- 3. gaps and spans


def _short_gaps(usable: np.ndarray, max_gap_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(filled (T,) bool, prev usable index (T,), next usable index (T,)) for interior gaps <= max_gap_frames."""
    n = usable.size
    frame = np.arange(n)
    prev_idx = np.maximum.accumulate(np.where(usable, frame, -1))
    next_idx = np.minimum.accumulate(np.where(usable, frame, n)[::-1])[::-1]
    interior = ~usable & (prev_idx >= 0) & (next_idx < n)
    filled = interior & (next_idx - prev_idx - 1 <= max_gap_frames)
    return filled, prev_idx, next_idx


def _fill_gaps(
    positions: np.ndarray, rotations: np.ndarray, widths: np.ndarray,
    filled: np.ndarray, prev_idx: np.ndarray, next_idx: np.ndarray,
) -> None:
    """In place: linear position/width and slerp orientation between the usable frames around each filled frame."""
    f = np.flatnonzero(filled)
    if f.size == 0:
        return
    a, b = prev_idx[f], next_idx[f]
    s = (f - a) / (b - a)
    positions[f] = positions[a] + s[:, None] * (positions[b] - positions[a])
    widths[f] = widths[a] + s * (widths[b] - widths[a])
    rotations[f] = quat_to_matrix(slerp(matrix_to_quat(rotations[a]), matrix_to_quat(rotations[b]), s))


def _kept_spans(covered: np.ndarray, config: FilterConfig) -> list[tuple[int, int]]:
    """Runs of covered frames, at least `min_span_frames` long; the longest only when trimming."""
    edges = np.diff(np.concatenate([[0], covered.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    spans = [(int(s), int(e)) for s, e in zip(starts, stops) if e - s >= config.min_span_frames]
    if config.long_gap == "trim" and len(spans) > 1:
        longest = max(range(len(spans)), key=lambda j: (spans[j][1] - spans[j][0], -j))
        spans = [spans[longest]]
    return spans


# --------------------------------------------------------------------------- 4. smoothing


def _windows(n: int, half_window: int) -> tuple[np.ndarray, np.ndarray]:
    """Window frame indices (n, W) and their offsets from the centre frame (n, W).

    Width W = min(2h + 1, n); centred inside, shifted to stay within [0, n) at the ends.
    """
    w = min(2 * half_window + 1, n)
    starts = np.clip(np.arange(n) - half_window, 0, n - w)
    index = starts[:, None] + np.arange(w)
    return index, (index - np.arange(n)[:, None]).astype(np.float64)


def _weights_at_zero(offsets: np.ndarray, order: int) -> np.ndarray:
    """(n, W) weights: least-squares polynomial of `order` through a window at `offsets (n, W)`, at offset 0.

    Row i of the result dotted with window values gives the fitted polynomial's value at the
    frame itself (Savitzky-Golay coefficients; one-sided windows at the ends get their own).
    The order is lowered for windows too short to determine it.
    """
    order = min(order, offsets.shape[1] - 1)
    design = offsets[..., None] ** np.arange(order + 1)              # (n, W, order + 1)
    return np.linalg.pinv(design)[:, 0, :]                           # row of the constant term


def _fit_at_zero(offsets: np.ndarray, values: np.ndarray, order: int) -> np.ndarray:
    """Least-squares polynomial through `values (n, W, D)` at `offsets (n, W)`, evaluated at offset 0: (n, D)."""
    return np.einsum("nw,nwd->nd", _weights_at_zero(offsets, order), values)


def _local_polynomial(values: np.ndarray, half_window: int, order: int) -> np.ndarray:
    """Savitzky-Golay smoothing of `values (n, D)` (polynomial `order`) with one-sided windows at the ends."""
    n = values.shape[0]
    if half_window == 0 or n < 3:
        return values.copy()
    index, offsets = _windows(n, half_window)
    return _fit_at_zero(offsets, values[index], order)


def _smooth_rotations(rotations: np.ndarray, half_window: int, order: int, iterations: int) -> np.ndarray:
    """Tangent-space local-polynomial smoothing of rotations `(n, 3, 3)` (see module docstring)."""
    n = rotations.shape[0]
    if half_window == 0 or n < 3:
        return rotations.copy()
    index, offsets = _windows(n, half_window)
    weights = _weights_at_zero(offsets, order)
    estimate = rotations.copy()
    for _ in range(iterations):
        # log(R_ref^T R_i) for every frame's window, around that frame's current estimate
        tangent = matrix_to_axis_angle(np.swapaxes(estimate, 1, 2)[:, None] @ rotations[index])
        estimate = estimate @ axis_angle_to_matrix(np.einsum("nw,nwd->nd", weights, tangent))
    return estimate
