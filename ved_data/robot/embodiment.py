"""A robot as an embodiment: from joint positions to the CER's pose and width and to the mask to remove.

T (the CER's pose in the camera) = T_cam_base · T_base_tcplink(q) · T_tcplink_gripper, where the last
factor is the gripper model's TCP offset and axes (`RobotConfig`); w = width_scale · (finger
separation along the opening axis) + width_offset. With a recorded TCP pose instead of joints,
`gripper_pose` gives the same T without a URDF.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ved_data.geometry.camera import CameraIntrinsics
from ved_data.robot.config import RobotConfig, RobotError
from ved_data.robot.description import RobotModel
from ved_data.robot.render import render_mask


@dataclass(frozen=True)
class RobotFrame:
    """The robot at one instant, in the camera frame: the CER's pose and width, and the robot's convex parts."""

    T_cam_gripper: np.ndarray  # (4, 4)
    width: float
    parts_cam: tuple[np.ndarray, ...]


def tcp_to_gripper(config: RobotConfig) -> np.ndarray:
    """(4, 4) T_tcplink_gripper: the gripper model's TCP offset and CER axes in the TCP link's frame."""
    T = np.eye(4)
    T[:3, :3] = config.R_tcp_gripper()
    T[:3, 3] = config.tcp_offset
    return T


def gripper_pose(config: RobotConfig, T_cam_tcplink: np.ndarray) -> np.ndarray:
    """The CER pose from a recorded pose of the TCP link in the camera frame (no URDF needed)."""
    return np.asarray(T_cam_tcplink, dtype=np.float64) @ tcp_to_gripper(config)


class RobotEmbodiment:
    """The configured robot, loaded once; `frame(q)` poses it, `mask(frame, ...)` renders what to remove."""

    def __init__(self, config: RobotConfig | None = None, model: RobotModel | None = None):
        self.config = config or RobotConfig()
        self.model = model or RobotModel(self.config.urdf, self.config.geometry)
        self._tcp_to_gripper = tcp_to_gripper(self.config)
        self._opening = np.asarray(self.config.opening_axis)
        nodes = set(self.model.scene.graph.nodes)
        for link in (self.config.base_link, self.config.tcp_link, *self.config.finger_links):
            if link not in nodes:
                raise RobotError(f"{self.model.path.name}: the [robot] section names link {link!r}, which the URDF lacks")

    def _extrinsics(self, T_cam_base: np.ndarray | None) -> np.ndarray:
        if T_cam_base is not None:
            return np.asarray(T_cam_base, dtype=np.float64)
        configured = self.config.extrinsics()
        if configured is None:
            raise RobotError("robot: no camera extrinsics (set robot.T_cam_base in the recipe or pass T_cam_base)")
        return configured

    def frame(self, joints: np.ndarray, T_cam_base: np.ndarray | None = None, with_parts: bool = True) -> RobotFrame:
        """Forward kinematics at `joints` (the URDF's actuated joints, in order) seen from the camera;
        `with_parts=False` skips posing the convex parts (only the CER's pose and width are needed)."""
        T_cam_base = self._extrinsics(T_cam_base)
        model, base = self.model, self.config.base_link
        model.set_joints(joints)
        T_base_tcp = model.link_pose(self.config.tcp_link, base)
        left, right = (model.link_pose(link, base)[:3, 3] for link in self.config.finger_links)
        opening_in_base = T_base_tcp[:3, :3] @ self._opening
        separation = abs(float(np.dot(left - right, opening_in_base)))
        width = self.config.width_scale * separation + self.config.width_offset
        parts: tuple[np.ndarray, ...] = ()
        if with_parts:
            node_poses = {node: T_cam_base @ T for node, T in model.node_poses(base).items()}
            parts = tuple(part.vertices @ node_poses[part.node][:3, :3].T + node_poses[part.node][:3, 3] for part in model.parts)
        return RobotFrame(T_cam_base @ T_base_tcp @ self._tcp_to_gripper, width, parts)

    def mask(self, frame: RobotFrame, intrinsics: CameraIntrinsics, depth_m: np.ndarray | None = None) -> np.ndarray:
        """(H, W) bool: the robot's pixels to remove (dilated, depth-gated when `depth_m` is given)."""
        return render_mask(frame.parts_cam, intrinsics, self.config.dilation_px, depth_m, self.config.depth_margin_m)
