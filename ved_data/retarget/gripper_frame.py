"""The gripper-aligned frame built from 3D hand landmarks (docs/conventions.md, exactly).

Why: the CER and the actions need a gripper pose T_t and a width w_t per frame; for human
demonstrations the paper builds them from the thumb-index pair (opening axis) and the
palm-to-grasp-point direction (approach axis). This module does only that construction, per
frame, with no temporal reasoning: flips, jitter and gaps are handled by `filtering`.

Construction (camera frame, metres):
- grasp point `o` = midpoint of thumb tip (4) and index tip (8)
- palm centre `c` = mean of landmarks 0, 5, 9, 13, 17
- x = normalize(index_tip - thumb_tip)                      (opening axis)
- z = normalize((o - c) - ((o - c)·x) x)                   (approach axis)
- y = z × x                                                (right-handed, det = +1)
- origin = o + R @ offset_gripper                          (optional offset, gripper frame)
- raw width = ‖index_tip - thumb_tip‖

Hidden fingertips: `episode_gripper_frames` first refines the thumb and index tips of a whole
episode with `opening_axis.refine_tips` (a per-episode palm-frame model of the opening axis,
fused with the lifted tips by how well each tip was seen), then applies this construction.

Invalid frames: their pose is all-NaN (so that any accidental use shows up as NaN rather than
as a plausible identity pose) and `valid` is False; `flag` tells why (`FrameFlag`). Valid
frames never contain NaN. `raw_width` is measured whenever both tips are finite, even on a
degenerate frame (coincident tips honestly measure ~0 width).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ved_data.geometry.rotations import make_pose
from ved_data.retarget.opening_axis import PALM_SAMPLE_LANDMARKS, OpeningAxisConfig, refine_tips

logger = logging.getLogger(__name__)

NUM_LANDMARKS = 21
THUMB_TIP = 4
INDEX_TIP = 8
PALM_LANDMARKS = (0, 5, 9, 13, 17)

# Tips closer than this (m) leave the opening axis undefined: below the noise of a depth-lifted
# fingertip (millimetres), the direction index - thumb is arbitrary.
DEFAULT_MIN_TIP_DISTANCE_M = 1e-3
# The palm->grasp-point vector must make at least asin(0.05) ≈ 2.9° with the opening axis, or
# its orthogonal component (the approach axis) is dominated by noise.
DEFAULT_MIN_APPROACH_SINE = 0.05
# Absolute floor on the orthogonal component's length (m), for hands squashed to a point.
DEFAULT_MIN_APPROACH_NORM_M = 1e-4


class FrameFlag(IntEnum):
    """Per-frame reason codes of `GripperFrames.flag` (0 = usable)."""

    OK = 0
    NAN_INPUT = 1  # a landmark the frame needs (tips or palm) is NaN/inf: hand not tracked
    DEGENERATE_TIPS = 2  # thumb and index tips coincide (< min_tip_distance): no opening axis
    DEGENERATE_COLLINEAR = 3  # palm->grasp-point vector collinear with the opening axis: no approach axis


class GripperFrameConfig(BaseModel):
    """Settings of the gripper-frame construction (recipe section `[frames]`)."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    offset_gripper: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Offset (m) of the gripper origin from the grasp point, in the gripper frame (x, y, z).
    E.g. (0, 0, 0.01) moves the origin 1 cm further along the approach axis."""
    min_tip_distance: float = Field(default=DEFAULT_MIN_TIP_DISTANCE_M, ge=0)
    """Thumb-index tip distance (m) below which the frame is flagged DEGENERATE_TIPS."""
    min_approach_sine: float = Field(default=DEFAULT_MIN_APPROACH_SINE, ge=0, lt=1)
    """Minimum sine of the angle between (grasp point - palm centre) and the opening axis."""
    min_approach_norm: float = Field(default=DEFAULT_MIN_APPROACH_NORM_M, ge=0)
    """Minimum length (m) of the approach component orthogonal to the opening axis."""
    opening_axis: OpeningAxisConfig = OpeningAxisConfig()
    """How the opening axis survives a hidden fingertip (`[frames.opening_axis]`, see `opening_axis`)."""


@dataclass(frozen=True)
class GripperFrames:
    """Per-frame gripper poses in the camera frame, built from landmarks.

    T_cam_gripper: (T, 4, 4) float64; all-NaN on invalid frames.
    raw_width: (T,) float64, thumb-index tip distance (m), before the width map; NaN only when a tip is NaN.
    valid: (T,) bool, True where the pose is usable.
    flag: (T,) int8, a `FrameFlag` code per frame.
    """

    T_cam_gripper: np.ndarray
    raw_width: np.ndarray
    valid: np.ndarray
    flag: np.ndarray
    axis_change_deg: np.ndarray | None = None
    """(T,) angle (deg) the hidden-tip refinement turned the opening axis by (`episode_gripper_frames`); None otherwise."""

    def flag_counts(self) -> dict[str, int]:
        """Number of frames per flag name, e.g. {"ok": 118, "nan_input": 2, ...} for stage counters."""
        return {f.name.lower(): int(np.count_nonzero(self.flag == f)) for f in FrameFlag}


def gripper_frame_from_landmarks(
    landmarks_cam: np.ndarray, config: GripperFrameConfig | None = None
) -> GripperFrames:
    """Gripper-aligned frames from 3D hand landmarks `(T, 21, 3)` in the camera frame (m).

    Returns `GripperFrames` with `T_cam_gripper (T, 4, 4)`, `raw_width (T,)`, `valid (T,)` and
    `flag (T,)`; see the module docstring for the construction and the invalid-frame policy.
    """
    landmarks_cam = np.asarray(landmarks_cam, dtype=np.float64)
    if landmarks_cam.ndim != 3 or landmarks_cam.shape[1:] != (NUM_LANDMARKS, 3):
        raise ValueError(
            f"gripper_frame_from_landmarks: expected landmarks (T, {NUM_LANDMARKS}, 3), got {landmarks_cam.shape}"
        )
    config = config or GripperFrameConfig()
    n = landmarks_cam.shape[0]

    thumb = landmarks_cam[:, THUMB_TIP]
    index = landmarks_cam[:, INDEX_TIP]
    palm_centre = landmarks_cam[:, PALM_LANDMARKS].mean(axis=1)
    grasp_point = 0.5 * (thumb + index)

    needed = np.concatenate([landmarks_cam[:, [THUMB_TIP, INDEX_TIP]], landmarks_cam[:, PALM_LANDMARKS]], axis=1)
    finite = np.all(np.isfinite(needed), axis=(1, 2))
    tips_finite = np.all(np.isfinite(thumb), axis=1) & np.all(np.isfinite(index), axis=1)

    opening = index - thumb
    raw_width = np.where(tips_finite, np.linalg.norm(np.where(tips_finite[:, None], opening, 0.0), axis=1), np.nan)
    tips_ok = finite & (raw_width >= config.min_tip_distance) & (raw_width > 0)
    x_axis = np.where(tips_ok[:, None], opening, 1.0) / np.where(tips_ok, raw_width, 1.0)[:, None]

    to_grasp = np.where(finite[:, None], grasp_point - palm_centre, 0.0)
    along = np.sum(to_grasp * x_axis, axis=1, keepdims=True)
    approach = to_grasp - along * x_axis
    approach_norm = np.linalg.norm(approach, axis=1)
    to_grasp_norm = np.linalg.norm(to_grasp, axis=1)
    approach_ok = (approach_norm >= config.min_approach_norm) & (
        approach_norm >= config.min_approach_sine * to_grasp_norm
    ) & (approach_norm > 0)

    flag = np.full(n, FrameFlag.OK, dtype=np.int8)
    flag[~approach_ok] = FrameFlag.DEGENERATE_COLLINEAR
    flag[~tips_ok] = FrameFlag.DEGENERATE_TIPS
    flag[~finite] = FrameFlag.NAN_INPUT
    valid = flag == FrameFlag.OK

    z_axis = approach / np.where(valid, approach_norm, 1.0)[:, None]
    y_axis = np.cross(z_axis, x_axis)
    R = np.stack([x_axis, y_axis, z_axis], axis=-1)
    origin = grasp_point + R @ np.asarray(config.offset_gripper, dtype=np.float64)
    T = make_pose(R, np.where(finite[:, None], origin, 0.0))
    T[~valid] = np.nan

    if not np.all(valid):
        counts = {f.name: int(np.count_nonzero(flag == f)) for f in FrameFlag if f != FrameFlag.OK}
        logger.debug("gripper frames: %d of %d invalid (%s)", n - int(valid.sum()), n, counts)
    return GripperFrames(T_cam_gripper=T, raw_width=raw_width, valid=valid, flag=flag)


def episode_gripper_frames(
    landmarks_cam: np.ndarray,
    measured_cam: np.ndarray,
    tip_measured: np.ndarray,
    config: GripperFrameConfig | None = None,
) -> GripperFrames:
    """Gripper frames of one episode whose fingertips may be hidden.

    landmarks_cam: (T, 21, 3) lifted landmarks (NaN on frames without a hand); measured_cam:
    (T, 21, 3) lifting's depth samples at the landmarks (NaN = none); tip_measured: (T, 21) bool,
    lifting kept the tip's own depth sample (it was seen). The thumb and index tips are refined
    by `opening_axis.refine_tips` (palm samples 0, 5, 9, 13, 17), then framed per frame.
    """
    config = config or GripperFrameConfig()
    landmarks = np.array(landmarks_cam, dtype=np.float64)
    measured = np.asarray(measured_cam, dtype=np.float64)
    seen = np.asarray(tip_measured, dtype=bool)
    if measured.shape != landmarks.shape or seen.shape != landmarks.shape[:2]:
        raise ValueError(f"episode_gripper_frames: landmarks {landmarks.shape}, samples {measured.shape} and "
                         f"tip flags {seen.shape} must be (T, 21, 3), (T, 21, 3), (T, 21)")
    palm = np.where(np.all(np.isfinite(landmarks), axis=(1, 2))[:, None, None],
                    measured[:, list(PALM_SAMPLE_LANDMARKS)], np.nan)
    refined = refine_tips(landmarks[:, THUMB_TIP], landmarks[:, INDEX_TIP], seen[:, THUMB_TIP], seen[:, INDEX_TIP],
                          palm, config.opening_axis)
    landmarks[:, THUMB_TIP], landmarks[:, INDEX_TIP] = refined.thumb, refined.index
    frames = gripper_frame_from_landmarks(landmarks, config)
    return GripperFrames(T_cam_gripper=frames.T_cam_gripper, raw_width=frames.raw_width, valid=frames.valid,
                         flag=frames.flag, axis_change_deg=refined.axis_change_deg)
