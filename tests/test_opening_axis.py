"""Tests of ved_data.retarget.opening_axis: the opening axis survives a hidden thumb tip."""

from __future__ import annotations

import numpy as np
import pytest

from ved_data.geometry.rotations import axis_angle_to_matrix
from ved_data.retarget.gripper_frame import GripperFrameConfig, episode_gripper_frames, gripper_frame_from_landmarks
from ved_data.retarget.opening_axis import (
    PALM_SAMPLE_LANDMARKS,
    OpeningAxisConfig,
    palm_rotations,
    palm_template,
    refine_tips,
)

# A right palm in its own frame (m): wrist, then index, middle, ring, pinky knuckles.
PALM_SHAPE = np.array([[0.0, 0.0, 0.0], [0.085, 0.03, 0.005], [0.09, 0.008, 0.0], [0.085, -0.012, 0.0], [0.075, -0.03, -0.004]])
AXIS_IN_PALM = np.array([0.8, 0.6, -0.05]) / np.linalg.norm([0.8, 0.6, -0.05])
GRASP_IN_PALM = np.array([0.13, 0.03, 0.04])


def _angle_deg(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    cos = np.sum(u * v, axis=-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def hand_episode(n: int = 60, hidden: slice = slice(25, 45), bias_m: float = 0.015, seed: int = 0,
                 axis_turn_deg_per_cm: float = 0.0):
    """An episode of a rigid palm turning in front of the camera, the tips at the grasp point
    +- width/2 along an axis fixed in the palm (optionally turning with the width), with 2 mm
    noise on seen tips and on palm samples, and the thumb tip hidden over `hidden`: there it is
    off by `bias_m` across the axis, steadily, as MediaPipe's guess behind an object is.

    Returns (truth thumb, truth index, measured thumb, measured index, thumb_seen, palm samples).
    """
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    rotvec = np.stack([0.6 * np.sin(2 * t), 0.8 * t - 0.4, 0.3 * np.cos(3 * t)], axis=1)
    R = axis_angle_to_matrix(rotvec)                                           # (T, 3, 3) palm -> camera
    origin = np.stack([0.1 * t - 0.05, 0.05 * np.sin(3 * t), 0.6 + 0.1 * t], axis=1)
    width = 0.09 - 0.035 * np.clip((t - 0.3) / 0.2, 0, 1) + 0.03 * np.clip((t - 0.75) / 0.1, 0, 1)
    turn = axis_angle_to_matrix(np.outer(np.radians(axis_turn_deg_per_cm) * 100 * (width - 0.09), [0, 0, 1.0]))
    axis_local = np.einsum("tij,j->ti", turn, AXIS_IN_PALM)
    axis_cam = np.einsum("tij,tj->ti", R, axis_local)
    grasp = origin + np.einsum("tij,j->ti", R, GRASP_IN_PALM)
    true_thumb = grasp - 0.5 * width[:, None] * axis_cam
    true_index = grasp + 0.5 * width[:, None] * axis_cam
    palm = origin[:, None] + np.einsum("tij,kj->tki", R, PALM_SHAPE) + rng.normal(scale=0.002, size=(n, 5, 3))
    thumb = true_thumb + rng.normal(scale=0.002, size=(n, 3))
    index = true_index + rng.normal(scale=0.002, size=(n, 3))
    across = np.cross(axis_cam, R[:, :, 2])
    thumb[hidden] += bias_m * across[hidden] / np.linalg.norm(across[hidden], axis=1, keepdims=True)
    seen = np.ones(n, dtype=bool)
    seen[hidden] = False
    return true_thumb, true_index, thumb, index, seen, palm


def test_hidden_thumb_no_longer_steers_the_axis():
    true_thumb, true_index, thumb, index, seen, palm = hand_episode()
    refined = refine_tips(thumb, index, seen, np.ones_like(seen), palm)
    truth = true_index - true_thumb
    raw_error = _angle_deg(index - thumb, truth)
    error = _angle_deg(refined.index - refined.thumb, truth)
    hidden = ~seen
    assert np.median(raw_error[hidden]) > 10  # the steady 15 mm bias the test is about
    assert np.median(error[hidden]) < 3, np.median(error[hidden])
    assert np.median(error[seen]) <= np.median(raw_error[seen]) + 0.5  # seen frames keep their measurement
    assert refined.model_used[hidden].all()
    # the width is the measured thumb-index distance, untouched
    np.testing.assert_allclose(np.linalg.norm(refined.index - refined.thumb, axis=1),
                               np.linalg.norm(index - thumb, axis=1), atol=1e-12)
    # the grasp point moves towards the truth where the thumb was hidden
    grasp_error = np.linalg.norm(0.5 * (refined.index + refined.thumb) - 0.5 * (true_index + true_thumb), axis=1)
    raw_grasp_error = np.linalg.norm(0.5 * (index + thumb) - 0.5 * (true_index + true_thumb), axis=1)
    assert np.median(grasp_error[hidden]) < 0.5 * np.median(raw_grasp_error[hidden])


def test_model_follows_an_axis_that_turns_with_the_width():
    """The axis turns 3 deg per cm of width in the palm; hidden frames take the direction seen at their own width."""
    hidden = slice(22, 32)  # the closing stretch, widths also seen while re-opening
    true_thumb, true_index, thumb, index, seen, palm = hand_episode(hidden=hidden, axis_turn_deg_per_cm=3.0, bias_m=0.0)
    thumb[hidden] = true_thumb[hidden]  # no bias: only the model's own error shows
    truth = true_index - true_thumb
    by_width = refine_tips(thumb, index, seen, np.ones_like(seen), palm)
    one_direction = refine_tips(thumb, index, seen, np.ones_like(seen), palm, OpeningAxisConfig(width_bandwidth_m=10.0))
    error = np.median(_angle_deg(by_width.index - by_width.thumb, truth)[hidden])
    error_one = np.median(_angle_deg(one_direction.index - one_direction.thumb, truth)[hidden])
    assert error < error_one


def test_a_palm_sample_on_an_occluder_is_dropped():
    true_thumb, true_index, thumb, index, seen, palm = hand_episode()
    palm[~seen, 1, 2] -= 0.05  # the grasped object in front of the index knuckle, 5 cm nearer
    refined = refine_tips(thumb, index, seen, np.ones_like(seen), palm)
    error = _angle_deg(refined.index - refined.thumb, true_index - true_thumb)
    assert np.median(error[~seen]) < 3


def test_palm_rotations_recover_the_palm_pose_with_missing_samples():
    rng = np.random.default_rng(3)
    R = axis_angle_to_matrix(rng.normal(size=(40, 3)))
    palm = np.einsum("tij,kj->tki", R, PALM_SHAPE) + np.array([0.0, 0.0, 0.6])
    palm[::3, 0] = np.nan  # wrist not sampled in a third of the frames
    palm[1, :3] = np.nan   # too few samples: no rotation
    template = palm_template(palm)
    rotation = palm_rotations(palm, template, outlier_m=0.015)
    assert np.isnan(rotation[1]).all()
    good = np.all(np.isfinite(rotation), axis=(1, 2))
    assert good.sum() == 39
    # the same camera-frame motion between any two frames as the truth's: R_t R_0^T
    relative = np.einsum("tij,kj->tik", rotation[good], rotation[0])
    truth = np.einsum("tij,kj->tik", R[good], R[0])
    np.testing.assert_allclose(relative, truth, atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(rotation[good]), 1.0, atol=1e-9)


def test_without_seen_frames_or_when_disabled_the_tips_stay_as_lifted():
    _, _, thumb, index, seen, palm = hand_episode()
    never_seen = refine_tips(thumb, index, np.zeros_like(seen), np.ones_like(seen), palm)
    disabled = refine_tips(thumb, index, seen, np.ones_like(seen), palm, OpeningAxisConfig(enabled=False))
    no_palm = refine_tips(thumb, index, seen, np.ones_like(seen), np.full_like(palm, np.nan))
    for refined in (never_seen, disabled, no_palm):
        np.testing.assert_array_equal(refined.thumb, thumb)
        np.testing.assert_array_equal(refined.index, index)
        assert not refined.model_used.any()


def test_episode_frames_are_proper_rotations_and_keep_nan_frames_invalid():
    true_thumb, true_index, thumb, index, seen, palm = hand_episode()
    n = len(seen)
    rng = np.random.default_rng(5)
    landmarks = 0.6 * np.ones((n, 21, 3)) + rng.normal(scale=0.03, size=(n, 21, 3))
    landmarks[:, 4], landmarks[:, 8] = thumb, index
    measured = np.full((n, 21, 3), np.nan)
    measured[:, list(PALM_SAMPLE_LANDMARKS)] = palm
    tip_measured = np.zeros((n, 21), dtype=bool)
    tip_measured[:, 4], tip_measured[:, 8] = seen, True
    landmarks[7] = np.nan  # a frame without a hand
    frames = episode_gripper_frames(landmarks, measured, tip_measured, GripperFrameConfig())
    plain = gripper_frame_from_landmarks(landmarks)
    np.testing.assert_array_equal(frames.valid, plain.valid)
    assert not frames.valid[7] and np.isnan(frames.T_cam_gripper[7]).all()
    R = frames.T_cam_gripper[frames.valid, :3, :3]
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-6)
    np.testing.assert_allclose(frames.raw_width[frames.valid], plain.raw_width[frames.valid], atol=1e-12)
    assert frames.axis_change_deg[~seen].min() > 5  # the hidden stretch was turned back


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="refine_tips"):
        refine_tips(np.zeros((3, 3)), np.zeros((3, 3)), np.ones(3, bool), np.ones(3, bool), np.zeros((3, 4, 3)))
