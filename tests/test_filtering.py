"""Property tests of ved_data.retarget.filtering on synthetic SE(3) trajectories."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from ved_data.geometry.rotations import axis_angle_to_matrix, geodesic_angle, make_pose, matrix_to_axis_angle
from ved_data.retarget.filtering import FilterConfig, filter_trajectory

FPS = 30.0


def constant_velocity(n: int, space_frame: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Poses `(n, 4, 4)` with constant linear and angular velocity, and a linearly opening width `(n,)`."""
    t = np.arange(n) / FPS
    R0 = axis_angle_to_matrix(np.array([0.4, -1.1, 0.7]))
    omega = np.array([0.3, -0.5, 1.0])  # rad/s
    steps = axis_angle_to_matrix(t[:, None] * omega)
    R = steps @ R0 if space_frame else R0 @ steps
    p = np.array([0.1, -0.05, 0.6]) + t[:, None] * np.array([0.1, -0.2, 0.05])
    return make_pose(R, p), 0.02 + 0.01 * t


def smooth_trajectory(n: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """A curved, slowly rotating trajectory `(n, 4, 4)` and width `(n,)`."""
    t = np.arange(n) / FPS
    p = np.stack([0.1 * np.sin(2.1 * t), 0.08 * np.cos(1.3 * t), 0.6 + 0.05 * np.sin(0.9 * t)], axis=1)
    v = np.stack([0.6 * np.sin(0.8 * t), 0.4 * np.cos(1.1 * t), 0.5 * t], axis=1)
    return make_pose(axis_angle_to_matrix(v), p), 0.05 + 0.03 * np.sin(1.5 * t)


def add_noise(T: np.ndarray, rng: np.random.Generator, sigma_p: float, sigma_r: float) -> np.ndarray:
    noisy = T.copy()
    noisy[:, :3, 3] += rng.normal(scale=sigma_p, size=(T.shape[0], 3))
    noisy[:, :3, :3] = T[:, :3, :3] @ axis_angle_to_matrix(rng.normal(scale=sigma_r, size=(T.shape[0], 3)))
    return noisy


def position_jitter(T: np.ndarray) -> float:
    return float(np.mean(np.linalg.norm(np.diff(T[:, :3, 3], n=2, axis=0), axis=1)))


def angular_jitter(T: np.ndarray) -> float:
    R = T[:, :3, :3]
    omega = matrix_to_axis_angle(np.swapaxes(R[:-1], 1, 2) @ R[1:])
    return float(np.mean(np.linalg.norm(np.diff(omega, axis=0), axis=1)))


def best_lag(reference: np.ndarray, signal: np.ndarray, max_lag: int = 10) -> int:
    """Lag (frames) maximizing the cross-correlation; positive = `signal` delayed w.r.t. `reference`."""
    ref = reference - reference.mean()
    sig = signal - signal.mean()
    lags = np.arange(-max_lag, max_lag + 1)
    m = max_lag
    scores = [np.dot(ref[m: len(ref) - m], sig[m + lag: len(sig) - m + lag]) for lag in lags]
    return int(lags[int(np.argmax(scores))])


@pytest.mark.parametrize("space_frame", [False, True])
def test_exact_on_constant_velocity_including_ends(space_frame):
    T, w = constant_velocity(90, space_frame)
    out = filter_trajectory(T, w, np.ones(90, bool), FPS)
    assert out.keep.all() and out.spans == [(0, 90)]
    np.testing.assert_allclose(out.T_cam_gripper, T, atol=1e-6)
    np.testing.assert_allclose(out.width, w, atol=1e-6)
    assert out.stats["rejected_outliers"] == 0 and out.stats["flips_corrected"] == 0


def test_exact_on_constant_pose():
    T = np.broadcast_to(make_pose(axis_angle_to_matrix(np.array([2.0, 0.5, -1.0])), np.array([0.0, 0.1, 0.7])),
                        (40, 4, 4)).copy()
    out = filter_trajectory(T, np.full(40, 0.04), np.ones(40, bool), FPS)
    np.testing.assert_allclose(out.T_cam_gripper, T, atol=1e-6)
    np.testing.assert_allclose(out.width, 0.04, atol=1e-12)


def test_noise_reduced_three_times_without_lag():
    rng = np.random.default_rng(1)
    truth, w = smooth_trajectory()
    noisy = add_noise(truth, rng, sigma_p=0.002, sigma_r=0.02)
    noisy_w = w + rng.normal(scale=0.002, size=w.shape)
    out = filter_trajectory(noisy, noisy_w, np.ones(len(w), bool), FPS)
    assert out.keep.all()
    assert position_jitter(noisy) / position_jitter(out.T_cam_gripper) >= 3.0
    assert angular_jitter(noisy) / angular_jitter(out.T_cam_gripper) >= 3.0
    # closer to the truth than the input, in position, rotation and width
    pos_err = lambda T: np.mean(np.linalg.norm(T[:, :3, 3] - truth[:, :3, 3], axis=1))
    assert pos_err(out.T_cam_gripper) < 0.6 * pos_err(noisy)
    assert np.mean(geodesic_angle(out.T_cam_gripper[:, :3, :3], truth[:, :3, :3])) < 0.6 * np.mean(
        geodesic_angle(noisy[:, :3, :3], truth[:, :3, :3]))
    assert np.mean(np.abs(out.width - w)) < np.mean(np.abs(noisy_w - w))
    # lag from cross-correlating the filtered velocity with the true one, per axis
    for axis in range(3):
        true_v = np.diff(truth[:, axis, 3])
        lag = best_lag(true_v, np.diff(out.T_cam_gripper[:, axis, 3]))
        assert abs(lag) <= 2


def test_single_spike_is_rejected_and_filled():
    truth, w = smooth_trajectory(120)
    T = truth.copy()
    T[50, :3, 3] += np.array([0.08, -0.05, 0.03])
    out = filter_trajectory(T, w, np.ones(120, bool), FPS)
    assert np.flatnonzero(out.rejected).tolist() == [50]
    assert np.flatnonzero(out.filled).tolist() == [50]
    assert out.keep.all() and out.stats["rejected_outliers"] == 1 and out.stats["filled_gaps"] == 1
    assert np.linalg.norm(out.T_cam_gripper[50, :3, 3] - truth[50, :3, 3]) < 0.003


def test_rotation_spike_and_spike_at_episode_start_are_rejected():
    truth, w = smooth_trajectory(80)
    T = truth.copy()
    T[30, :3, :3] = T[30, :3, :3] @ axis_angle_to_matrix(np.array([1.2, 0.0, 0.0]))
    T[0, :3, 3] += np.array([0.0, 0.1, 0.0])
    out = filter_trajectory(T, w, np.ones(80, bool), FPS)
    assert np.flatnonzero(out.rejected).tolist() == [0, 30]
    # frame 0 cannot be interpolated (no earlier frame): it is dropped, not extrapolated
    assert not out.keep[0] and out.keep[1:].all() and out.filled[30]
    assert geodesic_angle(out.T_cam_gripper[30, :3, :3], truth[30, :3, :3]) < 0.02


def test_three_frame_gap_is_filled_and_flagged():
    truth, w = smooth_trajectory(100)
    valid = np.ones(100, bool)
    valid[40:43] = False
    T = truth.copy()
    T[40:43] = np.nan
    out = filter_trajectory(T, w, valid, FPS)
    assert np.flatnonzero(out.filled).tolist() == [40, 41, 42]
    assert out.keep.all() and out.stats["filled_gaps"] == 1 and out.stats["filled_frames"] == 3
    assert np.all(np.isfinite(out.T_cam_gripper)) and np.all(np.isfinite(out.width))
    assert np.max(np.linalg.norm(out.T_cam_gripper[40:43, :3, 3] - truth[40:43, :3, 3], axis=1)) < 0.005


@pytest.mark.parametrize("mode", ["trim", "split"])
def test_ten_frame_gap_trims_or_splits(mode):
    truth, w = smooth_trajectory(100)
    valid = np.ones(100, bool)
    valid[30:40] = False
    out = filter_trajectory(truth, w, valid, FPS, FilterConfig(long_gap=mode))
    assert not out.filled.any()
    if mode == "trim":
        assert out.spans == [(40, 100)]
    else:
        assert out.spans == [(0, 30), (40, 100)]
    assert out.keep.sum() == sum(b - a for a, b in out.spans)
    assert np.all(np.isnan(out.T_cam_gripper[~out.keep])) and np.all(np.isfinite(out.T_cam_gripper[out.keep]))


def test_injected_flip_is_corrected():
    truth, w = smooth_trajectory(100)
    T = truth.copy()
    flip = np.diag([-1.0, -1.0, 1.0])
    T[30:35, :3, :3] = T[30:35, :3, :3] @ flip  # thumb and index swapped for 5 frames
    T[:2, :3, :3] = T[:2, :3, :3] @ flip  # ... and at the very start
    out = filter_trajectory(T, w, np.ones(100, bool), FPS)
    assert np.flatnonzero(out.flipped).tolist() == [0, 1, 30, 31, 32, 33, 34]
    assert out.stats["flips_corrected"] == 7 and out.stats["rejected_outliers"] == 0
    reference = filter_trajectory(truth, w, np.ones(100, bool), FPS)
    np.testing.assert_allclose(out.T_cam_gripper, reference.T_cam_gripper, atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_wandering_opening_axis_does_not_flip_the_rest(seed):
    """Ten frames with a random opening axis (tips nearly touching) must not flip what follows."""
    rng = np.random.default_rng(seed)
    truth, w = smooth_trajectory(120)
    T = truth.copy()
    T[50:60, :3, :3] = T[50:60, :3, :3] @ axis_angle_to_matrix(np.outer(rng.uniform(0, 2 * np.pi, 10), [0, 0, 1.0]))
    out = filter_trajectory(T, w, np.ones(120, bool), FPS)
    outside = np.r_[0:45, 65:120]
    assert not out.flipped[outside].any()
    assert np.max(geodesic_angle(out.T_cam_gripper[outside, :3, :3], truth[outside, :3, :3])) < 0.01


def test_valid_frame_with_nan_is_treated_as_missing():
    truth, w = smooth_trajectory(60)
    T = truth.copy()
    T[20, 0, 3] = np.nan
    out = filter_trajectory(T, w, np.ones(60, bool), FPS)
    assert out.filled[20] and np.all(np.isfinite(out.T_cam_gripper))


def test_config_from_dict_and_rejects_unknown_keys():
    config = FilterConfig.model_validate({"max_gap_frames": 2, "long_gap": "split"})
    assert config.max_gap_frames == 2 and config.long_gap == "split"
    assert config.pose_half_window == FilterConfig().pose_half_window
    with pytest.raises(ValidationError):
        FilterConfig.model_validate({"max_gap": 2})
    with pytest.raises(ValidationError):
        FilterConfig(long_gap="drop")


def test_shape_errors():
    T, w = constant_velocity(10)
    with pytest.raises(ValueError):
        filter_trajectory(T[:, :3], w, np.ones(10, bool), FPS)
    with pytest.raises(ValueError):
        filter_trajectory(T, w[:-1], np.ones(10, bool), FPS)


def constant_acceleration(n: int, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses `(n, 4, 4)` braking and turning at constant acceleration, fixed orientation; width `(n,)`."""
    t = np.arange(n) / fps
    p = np.array([0.1, -0.05, 0.6]) + t[:, None] * np.array([0.6, -0.3, 0.2]) + 0.5 * t[:, None] ** 2 * np.array([-2.0, 1.5, 0.5])
    R = np.broadcast_to(axis_angle_to_matrix(np.array([0.3, 0.2, -0.4])), (n, 3, 3))
    return make_pose(R, p), 0.04 + 0.0 * t


def test_order_two_is_exact_on_constant_acceleration_including_ends():
    """The default local parabola follows a reach that speeds up or brakes; a local line cannot."""
    T, w = constant_acceleration(15, 10.0)                          # stays below the speed limit
    out = filter_trajectory(T, w, np.ones(15, bool), 10.0)
    assert out.keep.all() and out.stats["rejected_outliers"] == 0
    np.testing.assert_allclose(out.T_cam_gripper[:, :3, 3], T[:, :3, 3], atol=1e-9)
    line = filter_trajectory(T, w, np.ones(15, bool), 10.0, FilterConfig(pose_order=1))
    assert np.max(np.linalg.norm(line.T_cam_gripper[:, :3, 3] - T[:, :3, 3], axis=1)) > 1e-3


def test_smoothing_window_in_seconds_follows_the_frame_rate():
    config = FilterConfig()
    assert config.half_windows(10.0)[0] == 2 and config.half_windows(30.0)[0] == 6
    assert config.half_windows(10.0)[1] == 2 and config.half_windows(30.0)[1] == 3
    frames = FilterConfig(pose_half_window_s=None, pose_half_window=4, rotation_half_window_s=None)
    assert frames.half_windows(10.0)[:2] == frames.half_windows(30.0)[:2] == (4, 4)
    # a shorter time window at 10 fps tracks a fast, curving reach better than a long one
    n, fps = 40, 10.0
    t = np.arange(n) / fps
    p = np.stack([0.2 * np.sin(4.0 * t), 0.1 * np.cos(3.0 * t), 0.6 + 0.05 * t], axis=1)
    T = make_pose(np.broadcast_to(np.eye(3), (n, 3, 3)), p)
    short = filter_trajectory(T, np.full(n, 0.04), np.ones(n, bool), fps)
    long = filter_trajectory(T, np.full(n, 0.04), np.ones(n, bool), fps, FilterConfig(pose_half_window_s=0.6))
    err = lambda out: np.mean(np.linalg.norm(out.T_cam_gripper[:, :3, 3] - p, axis=1))
    assert err(short) < 0.5 * err(long)
