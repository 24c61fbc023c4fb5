"""10-D gripper actions from filtered poses and widths, in the camera and (optionally) the robot base frame.

Why a module: the dataset stores actions as `[x, y, z, r00, r10, r20, r01, r11, r21, width]`
float32 (docs/conventions.md); building them in one place keeps the layout and the frame
conversion `T_base_gripper = T_base_cam @ T_cam_gripper` consistent across human and robot
data. `action[t]` is the absolute gripper pose and width *at frame t*; any shift to "next
pose" targets or chunking belongs to the dataset writer / policy, not here.
"""

from __future__ import annotations

import logging

import numpy as np

from ved_data.geometry.rotations import pose_to_action

logger = logging.getLogger(__name__)

# Tolerance on |R^T R - I| and |det R - 1| of the camera extrinsics.
EXTRINSICS_TOLERANCE = 1e-4


def build_actions(
    T_cam_gripper: np.ndarray, width: np.ndarray, T_base_cam: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Actions from poses `(T, 4, 4)` (camera frame) and widths `(T,)` (m).

    Returns {"action_cam": (T, 10) float32} plus "action_base": (T, 10) float32 when the
    extrinsics `T_base_cam (4, 4)` are given. Frames with NaN poses give NaN rows: trim them
    first (`trim_to_tracked`, or `FilteredTrajectory.keep`).
    """
    T_cam_gripper = np.asarray(T_cam_gripper, dtype=np.float64)
    width = np.asarray(width, dtype=np.float64)
    if T_cam_gripper.ndim != 3 or T_cam_gripper.shape[1:] != (4, 4):
        raise ValueError(f"build_actions: expected T_cam_gripper (T, 4, 4), got {T_cam_gripper.shape}")
    if width.shape != T_cam_gripper.shape[:1]:
        raise ValueError(f"build_actions: expected width ({T_cam_gripper.shape[0]},), got {width.shape}")
    actions = {"action_cam": pose_to_action(T_cam_gripper, width)}
    if T_base_cam is not None:
        T_base_cam = _checked_extrinsics(T_base_cam)
        actions["action_base"] = pose_to_action(T_base_cam @ T_cam_gripper, width)
    return actions


def trim_to_tracked(valid: np.ndarray) -> tuple[int, int]:
    """Half-open span `(start, stop)` from the first to the last valid frame of `valid (T,)`; (0, 0) if none.

    Frames inside the span may still be invalid (gaps for the filter to fill or split at).
    """
    valid = np.asarray(valid, dtype=bool)
    if valid.ndim != 1:
        raise ValueError(f"trim_to_tracked: expected valid (T,), got {valid.shape}")
    frames = np.flatnonzero(valid)
    if frames.size == 0:
        return 0, 0
    return int(frames[0]), int(frames[-1]) + 1


def _checked_extrinsics(T_base_cam: np.ndarray) -> np.ndarray:
    """`T_base_cam` as float64 after checking it is a finite rigid transform (4, 4)."""
    T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
    if T_base_cam.shape != (4, 4):
        raise ValueError(f"build_actions: expected T_base_cam (4, 4), got {T_base_cam.shape}")
    R = T_base_cam[:3, :3]
    rigid = (
        np.all(np.isfinite(T_base_cam))
        and np.allclose(R.T @ R, np.eye(3), atol=EXTRINSICS_TOLERANCE)
        and abs(np.linalg.det(R) - 1.0) < EXTRINSICS_TOLERANCE
        and np.allclose(T_base_cam[3], [0.0, 0.0, 0.0, 1.0])
    )
    if not rigid:
        raise ValueError(f"build_actions: T_base_cam is not a rigid transform (rotation part not in SO(3)):\n{T_base_cam}")
    return T_base_cam
