"""Perturbations of the gripper pose and the capped recovery trajectory back to the demonstration.

Why here and pure: the augmentation, its offline materialization and the tests all need the
same two facts — how T̃ is drawn from T, and which poses lead from T̃ back to T without any
step exceeding the paper's caps (v_max = 0.02 m/step, ω_max = 0.15 rad/step). Translation is
interpolated linearly, rotation by SLERP (geodesic on SO(3)), both at the same fractions k/S, k = 1..S, with

    S = max(ceil(‖p − p̃‖ / v_max), ceil(angle(R̃, R) / ω_max), 1)

so each step moves ‖Δp‖/S ≤ v_max and angle/S ≤ ω_max (SLERP moves at constant angular speed);
the last pose is T itself, exactly (copied, not interpolated). S ≥ 1 keeps T in the trajectory
even for a zero perturbation, so the chunk always reads [..., T_t, T_t+1, ...].
"""

from __future__ import annotations

import numpy as np

from ved_data.geometry.rotations import axis_angle_to_matrix, make_pose, matrix_to_axis_angle, pose_to_action

# Tolerance on ceil() so a ratio that is an integer up to rounding (e.g. 3.0000000000004) is not
# given one step more than it needs.
STEP_COUNT_TOLERANCE = 1e-9


def sample_perturbation(
    rng: np.random.Generator, max_rotation_rad: float, max_translation_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """One bounded rigid perturbation: rotation (3, 3) and camera-frame offset (3,).

    Axis uniform on the unit sphere, angle uniform in [0, max_rotation_rad]; offset uniform in
    the ball of radius `max_translation_m` (direction uniform, radius r·u^(1/3)).
    """
    axis = rng.normal(size=3)
    axis /= max(np.linalg.norm(axis), 1e-12)
    angle = rng.uniform(0.0, max_rotation_rad)
    direction = rng.normal(size=3)
    direction /= max(np.linalg.norm(direction), 1e-12)
    radius = max_translation_m * rng.uniform() ** (1.0 / 3.0)
    return axis_angle_to_matrix(axis * angle), direction * radius


def perturb_pose(T: np.ndarray, rotation: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """T̃ (4, 4): `T` (4, 4) rotated by `rotation` (3, 3) about its own origin, moved by `offset` (3,) (camera frame)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or np.shape(rotation) != (3, 3) or np.shape(offset) != (3,):
        raise ValueError(f"perturb_pose: expected T (4, 4), rotation (3, 3), offset (3,); got {T.shape}, {np.shape(rotation)}, {np.shape(offset)}")
    return make_pose(rotation @ T[:3, :3], T[:3, 3] + offset)


def _relative_rotation(T_from: np.ndarray, T_to: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of R_from^T R_to: the SO(3) log of the rotation still to go (angle in [0, pi])."""
    return matrix_to_axis_angle(T_from[:3, :3].T @ T_to[:3, :3])


def _step_count(distance: float, angle: float, v_max: float, omega_max: float) -> int:
    by_translation = int(np.ceil(distance / v_max - STEP_COUNT_TOLERANCE))
    by_rotation = int(np.ceil(angle / omega_max - STEP_COUNT_TOLERANCE))
    return max(by_translation, by_rotation, 1)


def recovery_steps(T_from: np.ndarray, T_to: np.ndarray, v_max: float, omega_max: float) -> int:
    """S: the fewest steps from `T_from` (4, 4) to `T_to` (4, 4) with no step above either cap."""
    if np.shape(T_from) != (4, 4) or np.shape(T_to) != (4, 4):
        raise ValueError(f"recovery_steps: expected two (4, 4) poses, got {np.shape(T_from)} and {np.shape(T_to)}")
    T_from, T_to = np.asarray(T_from, dtype=np.float64), np.asarray(T_to, dtype=np.float64)
    distance = float(np.linalg.norm(T_to[:3, 3] - T_from[:3, 3]))
    return _step_count(distance, float(np.linalg.norm(_relative_rotation(T_from, T_to))), v_max, omega_max)


def recovery_trajectory(T_from: np.ndarray, T_to: np.ndarray, v_max: float, omega_max: float) -> np.ndarray:
    """(S, 4, 4) poses after `T_from` leading to `T_to` (the last row is `T_to` exactly).

    Linear in translation; in rotation R_k = R_from · exp((k/S) · log(R_from^T R_to)), which is
    SLERP between the two orientations along the shorter arc (constant angular speed); k = 1..S,
    S from `recovery_steps`.
    """
    T_from = np.asarray(T_from, dtype=np.float64)
    T_to = np.asarray(T_to, dtype=np.float64)
    if T_from.shape != (4, 4) or T_to.shape != (4, 4):
        raise ValueError(f"recovery_trajectory: expected two (4, 4) poses, got {T_from.shape} and {T_to.shape}")
    rotvec = _relative_rotation(T_from, T_to)
    distance = float(np.linalg.norm(T_to[:3, 3] - T_from[:3, 3]))
    steps = _step_count(distance, float(np.linalg.norm(rotvec)), v_max, omega_max)
    fractions = np.arange(1, steps + 1, dtype=np.float64) / steps
    positions = T_from[:3, 3] + fractions[:, None] * (T_to[:3, 3] - T_from[:3, 3])
    rotations = T_from[:3, :3] @ axis_angle_to_matrix(fractions[:, None] * rotvec)
    poses = make_pose(rotations, positions)
    poses[-1] = T_to
    return poses


def recovery_action_chunk(
    recovery_poses: np.ndarray,
    width: float,
    demo_chunk: np.ndarray,
    demo_is_pad: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The augmented action chunk: the recovery, then the demonstration, cut to the chunk length.

    The original chunk at frame t is [a_t, a_t+1, ...] = [T_t+1, T_t+2, ...] (an action is the
    next frame's pose). After the recovery reaches T_t (its last pose), the demonstration goes on
    with T_t+1 = a_t, so the new chunk is concat(recovery, original chunk)[:H]: the demonstration
    is delayed by S steps and its tail beyond H is dropped. Padding never has to be invented:
    entries that were padding in the original chunk (past the episode's end; LeRobot fills them
    with the last frame's action) stay padding, shifted by S, and recovery steps are never padding.

    Args:
        recovery_poses: (S, 4, 4) from `recovery_trajectory`.
        width: gripper width held during the recovery (the demonstration's w_t), metres.
        demo_chunk: (H, 10) original action chunk (absolute targets).
        demo_is_pad: (H,) bool, LeRobot's `action_is_pad`.

    Returns:
        chunk (H, 10) float32 and is_pad (H,) bool.
    """
    demo_chunk = np.asarray(demo_chunk)
    horizon = demo_chunk.shape[0]
    if recovery_poses.ndim != 3 or recovery_poses.shape[1:] != (4, 4) or demo_chunk.shape != (horizon, 10) or np.shape(demo_is_pad) != (horizon,):
        raise ValueError(
            f"recovery_action_chunk: expected recovery (S, 4, 4), chunk (H, 10), is_pad (H,); "
            f"got {recovery_poses.shape}, {demo_chunk.shape}, {np.shape(demo_is_pad)}"
        )
    steps = recovery_poses.shape[0]
    recovery = pose_to_action(recovery_poses, np.full(steps, width))
    chunk = np.concatenate([recovery, demo_chunk.astype(np.float32)], axis=0)[:horizon]
    is_pad = np.concatenate([np.zeros(steps, dtype=bool), np.asarray(demo_is_pad, dtype=bool)])[:horizon]
    return chunk, is_pad
