"""The Panda (example-robot-data's URDF) rendered into a real RGB-D frame: its rendered mask removes the
robot and spares the scene, and the CER sits at the robot's TCP.

Scene: the TUM desk frame (tests/data/rgbd_tum_desk, a real Kinect capture) with the Panda's
*visual* meshes (135k triangles) ray-cast in at known joints as ground truth (`composite_robot`);
the mask under test is rendered from the *collision* geometry, as at deployment. Counts are points
of the cropped cloud (`rgbd_to_points`), the policy's input before voxelization.
"""

from __future__ import annotations

import numpy as np
import pytest

from ved_data.bench.deploy import DESK_INTRINSICS, DESK_WORKSPACE, PANDA_ON_DESK_JOINTS, desk_frame, panda_on_desk_extrinsics
from ved_data.cer import cer_template
from ved_data.deploy import LiveCanonicalizer
from ved_data.export.lerobot_features import LABEL_CER, unpack_cloud
from ved_data.geometry.pointcloud import rgbd_to_points
from ved_data.recipe import recipe_from_dict
from ved_data.robot import RobotConfig, RobotEmbodiment, RobotError, RobotModel
from ved_data.robot.composite import composite_robot


@pytest.fixture(scope="module")
def scene():
    color, depth = desk_frame()
    T_cam_base = panda_on_desk_extrinsics()
    visual = RobotModel("example-robot-data:panda", "visual")
    composite = composite_robot(color, depth, DESK_INTRINSICS, visual, PANDA_ON_DESK_JOINTS, T_cam_base, "panda_link0")
    robot = RobotEmbodiment()
    return {"color": color, "depth": depth, "composite": composite, "T_cam_base": T_cam_base, "robot": robot,
            "frame": robot.frame(PANDA_ON_DESK_JOINTS, T_cam_base)}


def _points(color, depth, keep):
    """How many cloud points the pixels `keep` give (valid depth, inside the workspace)."""
    return len(rgbd_to_points(color, depth, DESK_INTRINSICS, ~keep, DESK_WORKSPACE)[0])


def test_rendered_mask_removes_the_robot_and_spares_the_scene(scene) -> None:
    composite, robot = scene["composite"], scene["robot"]
    color, depth = composite.color, composite.depth_m
    mask = robot.mask(scene["frame"], DESK_INTRINSICS, depth)
    robot_points = _points(color, depth, composite.robot)
    scene_points = _points(color, depth, ~composite.robot)
    assert robot_points > 5000 and scene_points > 100_000  # the robot is a real part of the cloud
    robot_removed = 1 - _points(color, depth, composite.robot & ~mask) / robot_points
    scene_removed = 1 - _points(color, depth, ~composite.robot & ~mask) / scene_points
    assert robot_removed >= 0.99, robot_removed
    assert scene_removed <= 0.01, scene_removed
    # without the depth gate the 10 px dilation alone would eat several times more of the scene
    ungated = robot.mask(scene["frame"], DESK_INTRINSICS)
    assert 1 - _points(color, depth, ~composite.robot & ~ungated) / scene_points > 3 * scene_removed



def test_dilation_covers_calibration_and_joint_error(scene) -> None:
    """Extrinsics off by 3 mm and 0.3 degrees, every joint reading off by 0.5 degrees: the dilated,
    depth-gated mask still removes the robot and spares the scene; undilated it would miss part of it."""
    from scipy.spatial.transform import Rotation

    composite, robot = scene["composite"], scene["robot"]
    T = scene["T_cam_base"].copy()
    T[:3, 3] += (0.003, -0.003, 0.003)
    T[:3, :3] = Rotation.from_euler("xyz", [0.3, 0.3, 0.3], degrees=True).as_matrix() @ T[:3, :3]
    joints = PANDA_ON_DESK_JOINTS + np.deg2rad(0.5) * np.array([1, -1, 1, -1, 1, -1, 1, 0])
    frame = robot.frame(joints, T)
    color, depth = composite.color, composite.depth_m
    robot_points, scene_points = _points(color, depth, composite.robot), _points(color, depth, ~composite.robot)
    mask = robot.mask(frame, DESK_INTRINSICS, depth)
    assert 1 - _points(color, depth, composite.robot & ~mask) / robot_points >= 0.99
    assert 1 - _points(color, depth, ~composite.robot & ~mask) / scene_points <= 0.01
    undilated = RobotEmbodiment(robot.config.model_copy(update={"dilation_px": 0}), model=robot.model).mask(frame, DESK_INTRINSICS, depth)
    assert 1 - _points(color, depth, composite.robot & ~undilated) / robot_points < 0.99

def test_mask_render_agrees_with_ray_casting(scene) -> None:
    """The convex-part raster (deployment's renderer) against Open3D ray casting of the same parts."""
    from scipy.spatial import ConvexHull

    from ved_data.robot.render import raycast_depth, render_mask

    parts = scene["frame"].parts_cam
    vertices, faces, offset = [], [], 0
    for part in parts:
        hull = ConvexHull(part)
        vertices.append(part)
        faces.append(hull.simplices + offset)
        offset += len(part)
    ray_mask = raycast_depth(np.concatenate(vertices), np.concatenate(faces), DESK_INTRINSICS) > 0
    raster = render_mask(parts, DESK_INTRINSICS, dilation_px=0)
    import cv2

    assert (raster & ray_mask).sum() >= 0.995 * ray_mask.sum()  # covers every ray-cast robot pixel
    within_a_pixel = cv2.dilate(ray_mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert (raster & ~within_a_pixel).sum() <= 0.005 * ray_mask.sum()  # and no more than the outline's rounding


def test_cer_sits_at_the_tcp_within_a_millimetre(scene) -> None:
    """The CER in the live canonicalizer's cloud, fitted back to its template, sits at the URDF's own
    TCP frame (panda_hand_tcp, which the gripper model's offset does not read) and between the pads."""
    robot, T_cam_base = scene["robot"], scene["T_cam_base"]
    recipe = recipe_from_dict({"task": {"name": "t", "description": "t"},
                               "workspace": {"min": list(DESK_WORKSPACE.min), "max": list(DESK_WORKSPACE.max)}})
    live = LiveCanonicalizer(recipe, DESK_INTRINSICS, "cer_only", robot=robot)
    out = live(scene["composite"].color, scene["composite"].depth_m, PANDA_ON_DESK_JOINTS, T_cam_base=T_cam_base)
    points, labels = unpack_cloud(out["point_cloud"], out["point_cloud_label"])
    width = float(out["cer.width"][0])
    assert width == pytest.approx(2 * PANDA_ON_DESK_JOINTS[-1], abs=1e-6)  # Franka Hand: width = 2 x finger joint
    template = cer_template(width).astype(np.float64)
    cer = points[labels == LABEL_CER, :3].astype(np.float64)
    # Kabsch: the rigid transform taking the template onto the CER rows
    a, b = template - template.mean(0), cer - cer.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    R = (u @ np.diag([1, 1, np.sign(np.linalg.det(u @ vt))]) @ vt).T
    origin = cer.mean(0) - R @ template.mean(0)
    robot.model.set_joints(PANDA_ON_DESK_JOINTS)
    tcp = (T_cam_base @ robot.model.link_pose("panda_hand_tcp", "panda_link0"))[:3, 3]
    assert np.linalg.norm(origin - tcp) < 1e-3
    left, right = (T_cam_base @ robot.model.link_pose(f"panda_{side}finger", "panda_link0") for side in ("left", "right"))
    pads = [T[:3, :3] @ np.array([0, 0, 0.04525]) + T[:3, 3] for T in (left, right)]  # rubber-tip boxes' centres
    assert np.linalg.norm(origin - (pads[0] + pads[1]) / 2) < 1e-3


def test_a_recorded_tcp_pose_gives_the_same_cer_pose(scene) -> None:
    """Without a URDF: the CER pose from a recorded TCP-link (hand) pose equals forward kinematics'."""
    from ved_data.robot.embodiment import gripper_pose

    robot, T_cam_base = scene["robot"], scene["T_cam_base"]
    robot.model.set_joints(PANDA_ON_DESK_JOINTS)
    T_cam_hand = T_cam_base @ robot.model.link_pose("panda_hand", "panda_link0")
    np.testing.assert_allclose(gripper_pose(robot.config, T_cam_hand), scene["frame"].T_cam_gripper, atol=1e-12)


def test_bench_deploy_prints_one_json_line() -> None:
    import json

    from typer.testing import CliRunner

    from ved_data_cli.app import app

    result = CliRunner().invoke(app, ["bench", "deploy", "--json", "--repeats", "2"])
    assert result.exit_code == 0, result.output
    figures = json.loads(result.output.strip().splitlines()[-1])
    assert set(figures["added_latency_ms"]) == {"mask_cer", "cer_only"}
    assert figures["plain_ms"] > 0 and figures["ratio_vs_open3d"] > 0 and figures["frame_shape"] == [480, 640]


def test_bad_robot_input_is_one_clear_error(scene) -> None:
    with pytest.raises(RobotError, match="8 joint positions"):
        scene["robot"].frame(np.zeros(7), scene["T_cam_base"])
    with pytest.raises(RobotError, match="lacks"):
        RobotEmbodiment(RobotConfig(tcp_link="no_such_link"), model=scene["robot"].model)
    with pytest.raises(RobotError, match="extrinsics"):
        scene["robot"].frame(PANDA_ON_DESK_JOINTS)
    with pytest.raises(RobotError, match="no_such.urdf: no such URDF file"):
        RobotModel("/nowhere/no_such.urdf")
