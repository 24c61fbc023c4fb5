"""Teleoperated robot episodes in: a LeRobot dataset with RGB-D and joint states → a ved-data dataset.

Robot demonstrations become data that mixes with human data when they are canonicalized the same
way: the robot's arm removed with its rendered mask, the CER posed at its TCP by forward kinematics
and opened to its finger width, then the human export's own per-frame code, features, statistics
and provenance (`ved_data.canonical_frame`, `ved_data.export`). The two datasets then share their
features, and lerobot's `aggregate_datasets` merges them into one.

The source is any LeRobot dataset whose frames carry the colour image (`camera_key`), a registered
depth image (`depth_key`: lerobot's depth video, or an (H, W) / (H, W, 1) numeric feature, in the
unit its `info.depth_unit` names, millimetres by default) and the URDF's actuated joint positions
in URDF order (`joints_key`). LeRobot datasets record no camera calibration, so the intrinsics and
the base pose in the camera (extrinsics) are given here or in the recipe's `[robot]` section.
Robot trajectories need no retargeting filter (forward kinematics is exact), so an episode is one
span: the action of frame t is the CER pose and width of frame t+1, the last frame holds.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ved_data.canonical_frame import FrameSettings, canonicalize_frame
from ved_data.canonical_view import episode_background
from ved_data.errors import VedError
from ved_data.export.lerobot_features import dataset_features, observation_features, pack_cloud
from ved_data.export.writer import frame_targets, lerobot_dataset_writer, write_provenance
from ved_data.geometry.camera import CameraIntrinsics
from ved_data.geometry.rotations import pose_to_action
from ved_data.geometry.voxel import WorkspaceBox
from ved_data.recipe import Recipe
from ved_data.retarget.actions import build_actions
from ved_data.retarget.phases import PhaseConfig, recovery_eligible, segment_phases
from ved_data.robot.config import robot_config
from ved_data.robot.embodiment import RobotEmbodiment
from ved_data.stages.actions import next_in_span
from ved_data.stages.canonical import BACKGROUND_FRAMES, gripper_geometry

logger = logging.getLogger(__name__)

DEPTH_UNITS_M = {"mm": 0.001, "m": 1.0}


class RobotDatasetError(VedError, ValueError):
    """The robot source dataset lacks what the import needs (names the dataset, feature, episode)."""


@dataclass(frozen=True)
class RobotSource:
    """Where a robot LeRobot dataset keeps its colour, depth and joints."""

    root: Path
    repo_id: str | None = None
    camera_key: str = "observation.images.cam"
    depth_key: str | None = None  # default: camera_key + "_depth"
    joints_key: str = "observation.state"

    @property
    def depth(self) -> str:
        return self.depth_key or f"{self.camera_key}_depth"


@dataclass
class RobotEpisode:
    """One source episode, decoded: colours (T, H, W, 3) uint8, depths (T, H, W) float32 m, joints (T, J)."""

    index: int
    colors: np.ndarray
    depths: np.ndarray
    joints: np.ndarray


def open_robot_dataset(source: RobotSource) -> Any:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(source.root)
    dataset = LeRobotDataset(source.repo_id or f"local/{root.name}", root=root)
    missing = [k for k in (source.camera_key, source.depth, source.joints_key) if k not in dataset.meta.features]
    if missing:
        raise RobotDatasetError(f"{root}: the robot dataset lacks {', '.join(missing)} "
                                f"(it has {', '.join(sorted(dataset.meta.features))})")
    return dataset


def read_robot_episode(dataset: Any, source: RobotSource, episode_index: int) -> RobotEpisode:
    """Decode one episode's colour, depth (metres) and joints through lerobot's own reader."""
    feature = dataset.meta.features[source.depth]
    unit = (feature.get("info") or {}).get("depth_unit", "mm")
    if unit not in DEPTH_UNITS_M:
        raise RobotDatasetError(f"{source.root}: {source.depth} has depth unit {unit!r}; expected mm or m")
    episode = dataset.meta.episodes[episode_index]
    start, stop = int(episode["dataset_from_index"]), int(episode["dataset_to_index"])
    colors, depths, joints = [], [], []
    for index in range(start, stop):
        item = dataset[index]
        color = item[source.camera_key].numpy()
        colors.append((color.transpose(1, 2, 0) * 255).round().clip(0, 255).astype(np.uint8) if color.dtype != np.uint8 else color)
        depth = np.asarray(item[source.depth].numpy(), dtype=np.float32).squeeze()
        depths.append(depth * np.float32(DEPTH_UNITS_M[unit]))
        joints.append(np.asarray(item[source.joints_key].numpy(), dtype=np.float64))
    return RobotEpisode(episode_index, np.stack(colors), np.stack(depths), np.stack(joints))


def episode_robot_background(colors: np.ndarray, masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The canonical view's background of a robot episode: the per-pixel median over up to
    `BACKGROUND_FRAMES` evenly spread frames where the rendered mask leaves the pixel free
    (rendered masks are always trusted), as for human episodes."""
    picks = np.unique(np.linspace(0, len(colors) - 1, min(len(colors), BACKGROUND_FRAMES)).round().astype(int))
    return episode_background(colors[picks], masks[picks])


def import_robot_dataset(
    source: RobotSource,
    output: Path,
    recipe: Recipe,
    intrinsics: CameraIntrinsics,
    T_cam_base: np.ndarray | None = None,
    variant: str = "mask+cer",
    repo_id: str | None = None,
    robot: RobotEmbodiment | None = None,
    state: str = "cer",
) -> dict[str, Any]:
    """Canonicalize every episode of a robot LeRobot dataset into a new ved-data dataset at `output`.

    Returns the summary (repo_id, episodes, frames, fps, num_points), also in `meta/ved_data.json`.
    """
    output = Path(output)
    if output.exists() and any(output.iterdir()):
        raise RobotDatasetError(f"{output}: already exists and is not empty; give a new folder")
    robot = robot or RobotEmbodiment(robot_config(recipe.robot))
    dataset = open_robot_dataset(source)
    height, width = intrinsics.shape
    design = recipe.cer.design
    settings = FrameSettings.for_variant(variant, WorkspaceBox(tuple(recipe.workspace.min), tuple(recipe.workspace.max)),
                                         recipe.cloud.voxel_size, design, gripper_geometry(recipe))
    with_state = state != "none"
    camera_key = recipe.export.camera_key
    features = dataset_features(recipe.export.num_points, (height, width, 3), camera_key, with_state)
    repo_id = repo_id or f"ved-data/{recipe.task.name}_robot_{variant.replace('+', '_')}_{design}"
    fps = int(dataset.meta.fps)
    phase_config = PhaseConfig(**recipe.phases)
    frames_total = global_index = 0
    with lerobot_dataset_writer(output, repo_id, fps, features) as writer:
        for episode_index in range(dataset.meta.total_episodes):
            episode = read_robot_episode(dataset, source, episode_index)
            if episode.colors.shape[1:3] != (height, width):
                raise RobotDatasetError(f"{source.root}: episode {episode_index} frames are {episode.colors.shape[2]}x"
                                        f"{episode.colors.shape[1]}, the intrinsics say {width}x{height}")
            robot_frames = [robot.frame(q, T_cam_base) for q in episode.joints]
            poses = np.stack([f.T_cam_gripper for f in robot_frames])
            widths = np.asarray([f.width for f in robot_frames])
            masks = np.stack([robot.mask(f, intrinsics, d) for f, d in zip(robot_frames, episode.depths)])
            background, seen = episode_robot_background(episode.colors, masks) if settings.remove_embodiment else (None, None)
            phase = segment_phases(widths, poses[:, :3, 3], fps, phase_config)
            eligible = recovery_eligible(phase, widths, poses, None, phase_config)
            span = [(0, len(poses))]
            actions = build_actions(next_in_span(poses, span), next_in_span(widths, span))["action_cam"]
            states = pose_to_action(poses, widths)
            for t in range(len(poses)):
                frame = canonicalize_frame(episode.colors[t], episode.depths[t], intrinsics, masks[t], poses[t], widths[t],
                                           settings, background, seen)
                flat, labels, _ = pack_cloud(frame.points, frame.labels, recipe.export.num_points, seed=global_index)
                row = observation_features(flat, labels, frame.view, states[t], camera_key, with_state)
                row.update(frame_targets(actions[t], int(phase[t]), bool(eligible[t]), recipe.task.description))
                writer.add_frame(row)
                global_index += 1
            writer.save_episode()
            frames_total += len(poses)
            logger.info("imported robot episode %d: %d frames", episode_index, len(poses))
    summary = {"repo_id": repo_id, "episodes": int(dataset.meta.total_episodes), "frames": frames_total, "fps": fps,
               "num_points": recipe.export.num_points}
    camera = {"width": width, "height": height, "fx": intrinsics.fx, "fy": intrinsics.fy, "cx": intrinsics.cx,
              "cy": intrinsics.cy, "distortion": list(intrinsics.distortion) if intrinsics.distortion else None}
    write_provenance(output, recipe, variant, design, state, camera, summary,
                     source={"kind": "robot", "dataset": str(source.root), "urdf": robot.config.urdf})
    return summary
