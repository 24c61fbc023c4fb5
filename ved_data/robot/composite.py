"""A robot rendered into a real RGB-D frame, with its own ground truth: the test and benchmark scene.

No public RGB-D capture of a robot comes with its joint readings, exact extrinsics and a pixel
labelling, so the robot is put into a real scene frame instead: its visual meshes (the detailed
ones, not the collision parts that masks are rendered from) are ray-cast into the camera and
z-tested against the measured depth. Where the robot is nearer than the scene (or the scene has no
reading) its depth replaces the scene's and its pixels are painted its colour; those pixels are
the robot's ground truth, every other pixel with a reading is scene.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ved_data.geometry.camera import CameraIntrinsics
from ved_data.robot.description import RobotModel
from ved_data.robot.render import raycast_depth

ROBOT_RGB = (235, 235, 230)  # the Panda's white


@dataclass(frozen=True)
class CompositeFrame:
    color: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32
    robot: np.ndarray  # (H, W) bool, the pixels the robot shows in (ground truth)


def posed_mesh(model: RobotModel, joints: np.ndarray, T_cam_base: np.ndarray, base_link: str) -> tuple[np.ndarray, np.ndarray]:
    """All of the model's meshes at `joints`, concatenated, in the camera frame: (vertices, faces)."""
    model.set_joints(joints)
    vertices, faces, offset = [], [], 0
    for node, T in model.node_poses(base_link).items():
        mesh = model.meshes[node]
        T_cam = np.asarray(T_cam_base) @ T
        vertices.append(np.asarray(mesh.vertices) @ T_cam[:3, :3].T + T_cam[:3, 3])
        faces.append(np.asarray(mesh.faces) + offset)
        offset += len(mesh.vertices)
    return np.concatenate(vertices), np.concatenate(faces)


def composite_robot(
    color: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    model: RobotModel,
    joints: np.ndarray,
    T_cam_base: np.ndarray,
    base_link: str,
    rgb: tuple[int, int, int] = ROBOT_RGB,
) -> CompositeFrame:
    """The frame with the robot rendered in (see the module docstring)."""
    vertices, faces = posed_mesh(model, joints, T_cam_base, base_link)
    robot_depth = raycast_depth(vertices, faces, intrinsics)
    scene = np.asarray(depth_m, dtype=np.float32)
    robot = (robot_depth > 0) & ((scene <= 0) | (robot_depth < scene))
    out_color = color.copy()
    out_color[robot] = rgb
    out_depth = np.where(robot, robot_depth, scene).astype(np.float32)
    return CompositeFrame(out_color, out_depth, robot)
