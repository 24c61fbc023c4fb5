"""Round-trip and property tests of ved_data.geometry.rotations."""

from __future__ import annotations

import numpy as np
import pytest

from ved_data.geometry import rotations as rot


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """Uniform random rotations `(n, 3, 3)` from normalized Gaussian quaternions (independent path)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y**2 + z**2), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x**2 + z**2), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x**2 + y**2)], -1),
        ],
        -2,
    )


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def test_6d_is_first_two_columns_and_round_trips(rng):
    R = random_rotations(rng, 200).reshape(10, 20, 3, 3)
    x = rot.rotation_to_6d(R)
    assert x.shape == (10, 20, 6)
    np.testing.assert_array_equal(x[..., :3], R[..., :, 0])
    np.testing.assert_array_equal(x[..., 3:], R[..., :, 1])
    np.testing.assert_allclose(rot.rotation_from_6d(x), R, atol=1e-12)


def test_6d_gram_schmidt_projects_noisy_input_to_so3(rng):
    x = rng.normal(size=(500, 6))
    R = rot.rotation_from_6d(x)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    # column 0 keeps the direction of the first half
    np.testing.assert_allclose(R[:, :, 0], x[:, :3] / np.linalg.norm(x[:, :3], axis=1, keepdims=True), atol=1e-12)


def test_quat_round_trip_including_near_pi(rng):
    R = random_rotations(rng, 500)
    # add rotations within 1e-6 of pi about random axes: the hard case for naive conversions
    axes = rng.normal(size=(50, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R = np.concatenate([R, rot.axis_angle_to_matrix(axes * (np.pi - 1e-7)), np.eye(3)[None]])
    q = rot.matrix_to_quat(R)
    assert q.shape == (R.shape[0], 4)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(rot.quat_to_matrix(q), R, atol=1e-9)


def test_quat_matches_known_rotation():
    q = rot.matrix_to_quat(rot_z(np.pi / 2))
    np.testing.assert_allclose(q, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-12)


def test_quat_multiply_matches_matrix_product(rng):
    R1, R2 = random_rotations(rng, 100), random_rotations(rng, 100)
    q = rot.quat_multiply(rot.matrix_to_quat(R1), rot.matrix_to_quat(R2))
    np.testing.assert_allclose(rot.quat_to_matrix(q), R1 @ R2, atol=1e-10)


def test_geodesic_angle_self_zero_and_known_angle(rng):
    R = random_rotations(rng, 300)
    assert np.max(rot.geodesic_angle(R, R)) < 1e-7
    angles = rng.uniform(0.0, np.pi, size=300)
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R2 = R @ rot.axis_angle_to_matrix(axes * angles[:, None])
    np.testing.assert_allclose(rot.geodesic_angle(R, R2), angles, atol=1e-7)
    # tiny angles are resolved (arccos of the trace alone would return ~1e-8 noise or 0)
    np.testing.assert_allclose(rot.geodesic_angle(np.eye(3), rot_z(1e-9)), 1e-9, rtol=1e-6)


def test_axis_angle_round_trip(rng):
    v = rng.normal(size=(400, 3))
    v *= (rng.uniform(0, np.pi - 1e-3, size=400) / np.linalg.norm(v, axis=1))[:, None]
    v = np.concatenate([v, np.zeros((1, 3)), [[1e-10, 0, 0]]])
    R = rot.axis_angle_to_matrix(v)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(rot.matrix_to_axis_angle(R), v, atol=1e-9)
    np.testing.assert_allclose(rot.quat_to_axis_angle(rot.axis_angle_to_quat(v)), v, atol=1e-12)


def test_axis_angle_known_rotation():
    np.testing.assert_allclose(rot.axis_angle_to_matrix(np.array([0, 0, 0.3])), rot_z(0.3), atol=1e-15)


def test_slerp_endpoints_midpoint_and_shortest_arc(rng):
    R0, R1 = random_rotations(rng, 50), random_rotations(rng, 50)
    q0, q1 = rot.matrix_to_quat(R0), rot.matrix_to_quat(R1)
    np.testing.assert_allclose(rot.quat_to_matrix(rot.slerp(q0, q1, 0.0)), R0, atol=1e-10)
    np.testing.assert_allclose(rot.quat_to_matrix(rot.slerp(q0, q1, np.ones(50))), R1, atol=1e-10)
    mid = rot.quat_to_matrix(rot.slerp(q0, -q1, 0.5))  # sign of q1 must not matter
    d = rot.geodesic_angle(R0, R1)
    np.testing.assert_allclose(rot.geodesic_angle(R0, mid), d / 2, atol=1e-9)
    np.testing.assert_allclose(rot.geodesic_angle(mid, R1), d / 2, atol=1e-9)
    # nearly identical quaternions: no 0/0
    qa = rot.matrix_to_quat(rot_z(0.0))
    qb = rot.matrix_to_quat(rot_z(1e-12))
    assert np.all(np.isfinite(rot.slerp(qa, qb, 0.3)))


def test_quat_make_continuous_flips_to_one_hemisphere(rng):
    angles = np.linspace(0, 3 * np.pi, 40)  # crosses the w = 0 boundary
    q = rot.matrix_to_quat(rot.axis_angle_to_matrix(np.outer(angles % (2 * np.pi), [0, 0, 1.0])))
    q[5] *= -1
    q[7] = np.nan
    out = rot.quat_make_continuous(q)
    finite = np.all(np.isfinite(out), axis=1)
    seq = out[finite]
    assert np.all(np.sum(seq[1:] * seq[:-1], axis=1) > 0)
    np.testing.assert_allclose(np.abs(np.sum(out[finite] * q[finite], axis=1)), 1.0, atol=1e-12)
    assert np.all(np.isnan(out[7]))


def test_pose_action_round_trip_layout_and_dtype(rng):
    R = random_rotations(rng, 30)
    t = rng.normal(size=(30, 3))
    width = rng.uniform(0, 0.095, size=30)
    T = rot.make_pose(R, t)
    a = rot.pose_to_action(T, width)
    assert a.shape == (30, 10) and a.dtype == np.float32
    np.testing.assert_allclose(a[:, :3], t, atol=1e-6)
    np.testing.assert_allclose(a[:, 3:6], R[:, :, 0], atol=1e-6)  # r00, r10, r20
    np.testing.assert_allclose(a[:, 6:9], R[:, :, 1], atol=1e-6)  # r01, r11, r21
    np.testing.assert_allclose(a[:, 9], width, atol=1e-7)
    T_back, w_back = rot.action_to_pose(a)
    np.testing.assert_allclose(T_back, T, atol=1e-6)
    np.testing.assert_allclose(w_back, width, atol=1e-7)
    with pytest.raises(ValueError):
        rot.pose_to_action(T, width[:-1])


def test_invert_pose_and_make_pose(rng):
    T = rot.make_pose(random_rotations(rng, 20), rng.normal(size=(20, 3)))
    np.testing.assert_allclose(rot.invert_pose(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_allclose(rot.invert_pose(T), np.linalg.inv(T), atol=1e-12)


def test_shape_checks_raise():
    with pytest.raises(ValueError):
        rot.rotation_to_6d(np.zeros((3, 4)))
    with pytest.raises(ValueError):
        rot.quat_to_matrix(np.zeros(3))
    with pytest.raises(ValueError):
        rot.action_to_pose(np.zeros((2, 9)))
