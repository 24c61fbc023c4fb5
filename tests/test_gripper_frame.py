"""Tests of ved_data.retarget.gripper_frame and ved_data.retarget.width_map."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from ved_data.geometry.rotations import axis_angle_to_matrix
from ved_data.retarget.gripper_frame import (
    FrameFlag,
    GripperFrameConfig,
    gripper_frame_from_landmarks,
)
from ved_data.retarget.width_map import WidthMapConfig, is_closed, map_width

PALM = [0, 5, 9, 13, 17]


def hands_from_frames(R: np.ndarray, origin: np.ndarray, width: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Landmarks `(T, 21, 3)` whose gripper frame is exactly (R, origin, width) by construction.

    Tips at origin ± width/2 along x; palm landmarks spread around a centre 8 cm behind the grasp
    point along z (plus an arbitrary shift along x, which the construction must ignore); the
    other landmarks are random.
    """
    n = R.shape[0]
    x, z = R[:, :, 0], R[:, :, 2]
    lm = origin[:, None] + rng.normal(scale=0.03, size=(n, 21, 3))
    lm[:, 4] = origin - 0.5 * width[:, None] * x
    lm[:, 8] = origin + 0.5 * width[:, None] * x
    spread = rng.normal(scale=0.02, size=(n, 5, 3))
    spread -= spread.mean(axis=1, keepdims=True)
    centre = origin - 0.08 * z + rng.uniform(-0.03, 0.03, size=(n, 1)) * x
    lm[:, PALM] = centre[:, None] + spread
    return lm


def test_recovers_known_frame_and_width():
    rng = np.random.default_rng(0)
    n = 200
    R = axis_angle_to_matrix(rng.normal(size=(n, 3)))
    origin = rng.normal(size=(n, 3)) * 0.2 + np.array([0, 0, 0.6])
    width = rng.uniform(0.005, 0.12, n)
    frames = gripper_frame_from_landmarks(hands_from_frames(R, origin, width, rng))
    assert frames.valid.all() and np.all(frames.flag == FrameFlag.OK)
    np.testing.assert_allclose(frames.T_cam_gripper[:, :3, :3], R, atol=1e-9)
    np.testing.assert_allclose(frames.T_cam_gripper[:, :3, 3], origin, atol=1e-12)
    np.testing.assert_allclose(frames.raw_width, width, atol=1e-12)


def test_random_landmarks_give_proper_rotations():
    rng = np.random.default_rng(1)
    lm = rng.normal(scale=0.05, size=(1000, 21, 3)) + np.array([0, 0, 0.5])
    frames = gripper_frame_from_landmarks(lm)
    assert frames.valid.mean() > 0.95  # random hands are rarely degenerate
    R = frames.T_cam_gripper[frames.valid, :3, :3]
    assert np.all(np.isfinite(frames.T_cam_gripper[frames.valid]))
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.swapaxes(R, 1, 2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-6)
    # axes as the conventions define them
    v = frames.valid
    x_expected = lm[v, 8] - lm[v, 4]
    x_expected /= np.linalg.norm(x_expected, axis=1, keepdims=True)
    np.testing.assert_allclose(R[:, :, 0], x_expected, atol=1e-9)
    to_grasp = 0.5 * (lm[v, 4] + lm[v, 8]) - lm[v][:, PALM].mean(axis=1)
    assert np.all(np.sum(R[:, :, 2] * to_grasp, axis=1) > 0)  # z points from the palm to the grasp point
    np.testing.assert_allclose(frames.T_cam_gripper[v, 3], np.broadcast_to([0, 0, 0, 1.0], (v.sum(), 4)))


def test_offset_is_applied_in_gripper_frame():
    rng = np.random.default_rng(2)
    R = axis_angle_to_matrix(rng.normal(size=(10, 3)))
    origin = rng.normal(size=(10, 3))
    lm = hands_from_frames(R, origin, np.full(10, 0.05), rng)
    config = GripperFrameConfig.model_validate({"offset_gripper": [0.0, 0.005, 0.01]})
    frames = gripper_frame_from_landmarks(lm, config)
    np.testing.assert_allclose(frames.T_cam_gripper[:, :3, 3], origin + 0.005 * R[:, :, 1] + 0.01 * R[:, :, 2], atol=1e-9)


def test_degenerate_and_missing_hands_are_flagged_not_nan_valid():
    rng = np.random.default_rng(3)
    R = np.broadcast_to(np.eye(3), (4, 3, 3))
    lm = hands_from_frames(R, np.zeros((4, 3)), np.full(4, 0.05), rng)
    lm[1, 8] = lm[1, 4]  # coincident tips
    lm[2, PALM] = lm[2, 4] + np.outer(np.linspace(-0.05, 0.05, 5), [1.0, 0, 0])  # palm on the opening axis
    lm[3, 9] = np.nan  # tracking lost
    frames = gripper_frame_from_landmarks(lm)
    assert frames.flag.tolist() == [FrameFlag.OK, FrameFlag.DEGENERATE_TIPS, FrameFlag.DEGENERATE_COLLINEAR, FrameFlag.NAN_INPUT]
    assert frames.valid.tolist() == [True, False, False, False]
    assert np.all(np.isfinite(frames.T_cam_gripper[0]))
    assert np.all(np.isnan(frames.T_cam_gripper[1:]))
    assert frames.raw_width[1] == 0.0 and np.isfinite(frames.raw_width[3])  # tips still measured
    assert frames.flag_counts() == {"ok": 1, "nan_input": 1, "degenerate_tips": 1, "degenerate_collinear": 1}


def test_landmark_not_used_may_be_nan():
    rng = np.random.default_rng(4)
    lm = hands_from_frames(np.eye(3)[None], np.zeros((1, 3)), np.array([0.04]), rng)
    lm[0, 12] = np.nan  # middle fingertip is not part of the construction
    assert gripper_frame_from_landmarks(lm).valid[0]


def test_shape_and_config_errors():
    with pytest.raises(ValueError):
        gripper_frame_from_landmarks(np.zeros((5, 20, 3)))
    with pytest.raises(ValidationError):
        GripperFrameConfig.model_validate({"offset": [0, 0, 0]})


def test_width_map_clips_and_flags_closed():
    config = WidthMapConfig.model_validate({"scale": 1.2, "offset": -0.012})
    raw = np.array([0.0, 0.01, 0.05, 0.2, np.nan])
    w = map_width(raw, config)
    np.testing.assert_allclose(w[:4], [0.0, 0.0, 0.048, 0.095])
    assert np.isnan(w[4])
    assert is_closed(w, config).tolist() == [True, True, False, False, False]
    assert WidthMapConfig().max_width == 0.095
