"""Tests of ved_data.retarget.actions."""

from __future__ import annotations

import numpy as np
import pytest

from ved_data.geometry.rotations import action_to_pose, axis_angle_to_matrix, make_pose
from ved_data.retarget.actions import build_actions, trim_to_tracked


def poses(n: int, rng: np.random.Generator) -> np.ndarray:
    return make_pose(axis_angle_to_matrix(rng.normal(size=(n, 3))), rng.normal(size=(n, 3)))


def test_camera_actions_layout():
    rng = np.random.default_rng(0)
    T = poses(12, rng)
    width = rng.uniform(0, 0.095, 12)
    actions = build_actions(T, width)
    assert set(actions) == {"action_cam"}
    a = actions["action_cam"]
    assert a.shape == (12, 10) and a.dtype == np.float32
    np.testing.assert_allclose(a[:, :3], T[:, :3, 3], atol=1e-6)
    np.testing.assert_allclose(a[:, 3:6], T[:, :3, 0], atol=1e-6)
    np.testing.assert_allclose(a[:, 6:9], T[:, :3, 1], atol=1e-6)
    np.testing.assert_allclose(a[:, 9], width, atol=1e-7)


def test_base_actions_apply_extrinsics():
    rng = np.random.default_rng(1)
    T = poses(8, rng)
    width = rng.uniform(0, 0.095, 8)
    T_base_cam = make_pose(axis_angle_to_matrix(np.array([np.pi / 2, 0.0, 0.0])), np.array([0.5, 0.0, 0.4]))
    actions = build_actions(T, width, T_base_cam)
    T_back, w_back = action_to_pose(actions["action_base"])
    # a point known in the gripper frame lands where the extrinsics say it should
    p_gripper = np.array([0.01, -0.02, 0.03, 1.0])
    expected = T_base_cam @ (T @ p_gripper)[..., None]
    np.testing.assert_allclose(T_back @ p_gripper, expected[..., 0], atol=1e-5)
    np.testing.assert_allclose(w_back, width, atol=1e-7)
    # camera-frame actions are unchanged by giving extrinsics
    np.testing.assert_array_equal(actions["action_cam"], build_actions(T, width)["action_cam"])


def test_non_rigid_extrinsics_rejected():
    rng = np.random.default_rng(2)
    T = poses(3, rng)
    with pytest.raises(ValueError, match="rigid"):
        build_actions(T, np.zeros(3), np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ValueError):
        build_actions(T, np.zeros(4))


def test_trim_to_tracked():
    valid = np.array([False, False, True, False, True, True, False])
    assert trim_to_tracked(valid) == (2, 6)
    assert trim_to_tracked(np.zeros(5, bool)) == (0, 0)
    assert trim_to_tracked(np.ones(3, bool)) == (0, 3)


def test_landmarks_to_actions_end_to_end():
    """The whole chain on a synthetic pinch: landmarks -> frames -> width -> filter -> phases -> actions."""
    from ved_data.retarget import (
        Phase, WidthMapConfig, filter_trajectory, gripper_frame_from_landmarks, map_width, recovery_eligible,
        segment_phases,
    )

    rng = np.random.default_rng(5)
    n, fps = 90, 30.0
    frame = np.arange(n)
    R = axis_angle_to_matrix(np.stack([0.2 * np.sin(frame / fps), 0.1 * frame / fps, np.full(n, 2.0)], axis=1))
    x, z = R[:, :, 0], R[:, :, 2]
    moving = (frame < 20) | ((frame >= 40) & (frame < 60)) | (frame >= 75)
    origin = np.array([0.0, 0.0, 0.6]) + np.cumsum(moving * 0.3 / fps)[:, None] * np.array([1.0, 0.0, 0.0])
    surface_gap = 0.012  # fingertip surfaces never touch
    width = np.interp(frame, [0, 25, 33, 62, 70, n], [0.08, 0.08, 0.0, 0.0, 0.08, 0.08]) + surface_gap
    lm = origin[:, None] + rng.normal(scale=0.03, size=(n, 21, 3))
    lm[:, 4], lm[:, 8] = origin - 0.5 * width[:, None] * x, origin + 0.5 * width[:, None] * x
    lm[:, [0, 5, 9, 13, 17]] = (origin - 0.08 * z)[:, None] + np.array([[-1, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 0]]) * 0.02
    lm += rng.normal(scale=0.001, size=lm.shape)
    lm[45:47] = np.nan  # hand lost for two frames

    frames = gripper_frame_from_landmarks(lm)
    gripper_width = map_width(frames.raw_width, WidthMapConfig(offset=-surface_gap))
    filtered = filter_trajectory(frames.T_cam_gripper, gripper_width, frames.valid, fps)
    assert filtered.keep.all() and filtered.filled[45:47].all()
    phase = segment_phases(filtered.width, filtered.T_cam_gripper[:, :3, 3], fps)
    assert abs(int(np.argmax(phase == Phase.GRASP)) - 25) <= 3 and abs(int(np.argmax(phase == Phase.RETREAT)) - 70) <= 3
    eligible = recovery_eligible(phase, filtered.width, filtered.T_cam_gripper, None)
    assert eligible[:20].all() and not eligible[35:60].any() and eligible[75:].all()
    actions = build_actions(filtered.T_cam_gripper, filtered.width)["action_cam"]
    assert actions.shape == (n, 10) and np.all(np.isfinite(actions))
    np.testing.assert_allclose(actions[:, :3], origin, atol=0.01)  # speed steps 0 <-> 0.3 m/s get rounded
    # opening axis: tight while the hand is open; with the tips 12 mm apart, 1 mm landmark
    # noise tilts it by ~5 degrees, which smoothing only partly removes
    axis_error = np.linalg.norm(actions[:, 3:6] - x, axis=1)
    hand_open = width > 0.06
    assert axis_error[hand_open].max() < 0.03 and axis_error.max() < 0.15
