"""`ved-data bench deploy`: what canonicalizing a live robot's observation adds to the plain cloud path.

On one real 640x480 RGB-D frame (the TUM desk, tests/data/rgbd_tum_desk) with the Panda rendered in
at known joints (`ved_data.robot.composite`), pinned to one CPU core, each mode of the live
canonicalizer is timed against the plain cloud path in the same run: `vanilla` (deproject, crop,
voxelize, pack: what any point-cloud policy needs anyway). The calls run round-robin and
`added_latency_ms[mode]` is the median over rounds of (mode − vanilla) in the same round, in CPU
time of the one core (`_wall`: the same in wall time, which on a shared machine also counts waits): `mask_cer` adds forward kinematics, the rendered mask and the view's
fill, `cer_only` the CER and its drawing. `ratio_vs_open3d` = Open3D's `create_from_rgbd_image →
crop → voxel_down_sample` on the same frame over the plain path (> 1: ours is faster). The
`_near` figures: the same robot 1.25 m from the camera instead of 2.05 m (13 % of the frame, not 4 %).
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from pathlib import Path
from typing import Any, Iterator

import cv2
import numpy as np

from ved_data.geometry.camera import CameraIntrinsics
from ved_data.geometry.voxel import WorkspaceBox

logger = logging.getLogger(__name__)

DESK_FRAME_DIR = Path(__file__).resolve().parents[2] / "tests" / "data" / "rgbd_tum_desk"
DESK_DEPTH_SCALE = 1 / 5000  # TUM RGB-D: value / 5000 = metres
DESK_INTRINSICS = CameraIntrinsics(640, 480, fx=525.0, fy=525.0, cx=319.5, cy=239.5)  # Open3D's TUM default
# The desk is 1.8-3 m from the Kinect, beyond the paper's 1.3 m crop: a box around the scene instead.
DESK_WORKSPACE = WorkspaceBox(min=(-1.5, -1.2, 0.3), max=(1.5, 1.2, 3.5))
# The Panda standing on the desk, base 2.05 m from the camera, facing it at 35 degrees, arm raised.
PANDA_ON_DESK_JOINTS = np.array([0.0, 0.2, 0.0, -2.0, 0.0, 2.3, 0.785, 0.03])


# The same robot 1.25 m from the camera, in front of the desk: 13 % of the frame instead of 4 %.
PANDA_NEAR_BASE_M = (0.1, 0.25, 1.25)


def panda_on_desk_extrinsics(base_position: tuple[float, float, float] = (0.15, 0.02, 2.05)) -> np.ndarray:
    """T_cam_base of the desk scene: base z up (camera −y), base x toward the camera, turned 35° about z."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    facing = np.column_stack([[0, 0, -1], [1, 0, 0], [0, -1, 0]]).astype(float)
    T[:3, :3] = facing @ Rotation.from_euler("z", 35, degrees=True).as_matrix()
    T[:3, 3] = base_position
    return T


def desk_frame(frame_dir: Path = DESK_FRAME_DIR) -> tuple[np.ndarray, np.ndarray]:
    """The TUM desk frame: (H, W, 3) uint8 RGB and (H, W) float32 depth in metres."""
    color_path, depth_path = frame_dir / "TUM_color.png", frame_dir / "TUM_depth.png"
    color, depth = cv2.imread(str(color_path), cv2.IMREAD_COLOR), cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
    if color is None or depth is None:
        raise FileNotFoundError(f"{frame_dir}: TUM_color.png / TUM_depth.png missing or unreadable")
    return cv2.cvtColor(color, cv2.COLOR_BGR2RGB), depth.astype(np.float32) * np.float32(DESK_DEPTH_SCALE)


@contextlib.contextmanager
def one_core() -> Iterator[int]:
    """Pin this process to one CPU core (and OpenCV to one thread) for the block; yields the core."""
    before_affinity = os.sched_getaffinity(0)
    before_threads = cv2.getNumThreads()
    core = min(before_affinity)
    os.sched_setaffinity(0, {core})
    cv2.setNumThreads(1)
    try:
        yield core
    finally:
        os.sched_setaffinity(0, before_affinity)
        cv2.setNumThreads(before_threads)


def _interleaved_ms(calls: dict[str, Any], repeats: int, warmup: int = 3) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(repeats,) CPU and wall ms per call of each function, run round-robin (order rotated each
    round), so that a change of machine load hits every function alike and per-round differences
    cancel it. CPU time (`time.thread_time`) is what one core spends on the frame, whatever else
    shares that core; wall time also counts the waits for it."""
    names = list(calls)
    for _ in range(warmup):
        for name in names:
            calls[name]()
    cpu = {name: np.zeros(repeats) for name in names}
    wall = {name: np.zeros(repeats) for name in names}
    for round_index in range(repeats):
        shift = round_index % len(names)
        for name in names[shift:] + names[:shift]:
            start_cpu, start_wall = time.thread_time(), time.perf_counter()
            calls[name]()
            cpu[name][round_index] = 1e3 * (time.thread_time() - start_cpu)
            wall[name][round_index] = 1e3 * (time.perf_counter() - start_wall)
    return cpu, wall


def bench_deploy(repeats: int = 30, frame_dir: Path = DESK_FRAME_DIR) -> dict[str, Any]:
    """Per-frame latency of the live canonicalizer's modes against the plain cloud path (see module doc)."""
    import open3d as o3d

    from ved_data.deploy import LiveCanonicalizer
    from ved_data.recipe import recipe_from_dict
    from ved_data.robot import RobotEmbodiment, RobotModel
    from ved_data.robot.composite import composite_robot

    color, depth = desk_frame(frame_dir)
    joints = PANDA_ON_DESK_JOINTS
    visual = RobotModel("example-robot-data:panda", "visual")
    recipe = recipe_from_dict({"task": {"name": "deploy_bench", "description": "bench"},
                               "workspace": {"min": list(DESK_WORKSPACE.min), "max": list(DESK_WORKSPACE.max)}})
    robot = RobotEmbodiment()
    background = color  # the robot-free frame: what a user captures once before deployment
    canonicalizers = {mode: LiveCanonicalizer(recipe, DESK_INTRINSICS, mode, robot=robot, background=background)
                      for mode in ("vanilla", "cer_only", "mask_cer")}
    pinhole = o3d.camera.PinholeCameraIntrinsic(640, 480, DESK_INTRINSICS.fx, DESK_INTRINSICS.fy,
                                                DESK_INTRINSICS.cx, DESK_INTRINSICS.cy)
    box = o3d.geometry.AxisAlignedBoundingBox(DESK_WORKSPACE.min_array, DESK_WORKSPACE.max_array)
    figures: dict[str, Any] = {}
    modes = ("vanilla", "cer_only", "mask_cer")
    for scene_name, T_cam_base in (("", panda_on_desk_extrinsics()), ("_near", panda_on_desk_extrinsics(PANDA_NEAR_BASE_M))):
        scene = composite_robot(color, depth, DESK_INTRINSICS, visual, joints, T_cam_base, "panda_link0")

        def run_open3d(scene=scene) -> None:
            rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
                o3d.geometry.Image(np.ascontiguousarray(scene.color)), o3d.geometry.Image(scene.depth_m),
                depth_scale=1.0, depth_trunc=float(np.inf), convert_rgb_to_intensity=False)
            o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, pinhole).crop(box).voxel_down_sample(0.005)

        calls = {mode: (lambda c=c, s=scene, T=T_cam_base: c(s.color, s.depth_m, joints, T_cam_base=T)) for mode, c in canonicalizers.items()}
        calls["open3d"] = run_open3d
        calls["fk_and_mask"] = lambda s=scene, T=T_cam_base: robot.mask(robot.frame(joints, T), DESK_INTRINSICS, s.depth_m)
        with one_core() as core:
            cpu, wall = _interleaved_ms(calls, repeats)
        for suffix, times in ((scene_name, cpu), (f"{scene_name}_wall", wall)):
            plain = float(np.median(times["vanilla"]))
            figures[f"added_latency_ms{suffix}"] = {mode: float(np.median(times[mode] - times["vanilla"])) for mode in ("mask_cer", "cer_only")}
            figures[f"mode_ms{suffix}"] = {mode: float(np.median(times[mode])) for mode in modes}
            figures[f"plain_ms{suffix}"] = plain
            figures[f"open3d_ms{suffix}"] = float(np.median(times["open3d"]))
            figures[f"ratio_vs_open3d{suffix}"] = figures[f"open3d_ms{suffix}"] / plain
            figures[f"fk_and_mask_ms{suffix}"] = float(np.median(times["fk_and_mask"]))
        figures[f"robot_pixel_share{scene_name}"] = float(scene.robot.mean())
    figures["frame_shape"] = [int(s) for s in scene.depth_m.shape]
    figures["core"] = core
    figures["repeats"] = repeats
    figures["open3d_omp_num_threads"] = os.environ.get("OMP_NUM_THREADS", "unset (pinned to one core)")
    logger.info("deploy: plain %.2f ms, +%.2f ms mask_cer, +%.2f ms cer_only (CPU time)", figures["plain_ms"],
                figures["added_latency_ms"]["mask_cer"], figures["added_latency_ms"]["cer_only"])
    return figures
