"""The live canonicalizer: one RGB-D frame and the robot state in, the policy's canonical observation out.

The paper deploys a policy trained on canonicalized human data by canonicalizing the robot's
observations the same way: the robot's own arm removed (its mask rendered from the URDF at the
current joints) and the CER posed at its TCP (`mask_cer`), or only the CER added (`cer_only`, the
paper's cheaper deployment, 92 % against 96 %). Everything else — crop, voxel grid, CER design and
geometry, cloud packing, state layout, the canonical RGB view — is the training export's own code
(`ved_data.canonical_frame`, `ved_data.export.lerobot_features`) with the training dataset's own
settings (`from_dataset` reads them from the dataset's `meta/ved_data.json`), so the observation a
policy sees at deployment is the one it would have been trained on for the same frame and state.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ved_data.artifacts import depth_to_mm
from ved_data.canonical_frame import FrameSettings, canonicalize_frame
from ved_data.export.frame_table import PROVENANCE_FILE, DatasetFormatError
from ved_data.export.lerobot_features import observation_features, pack_cloud
from ved_data.geometry.camera import CameraIntrinsics
from ved_data.geometry.rotations import pose_to_action
from ved_data.geometry.voxel import WorkspaceBox
from ved_data.recipe import Recipe, recipe_from_dict
from ved_data.robot.config import RobotError, robot_config
from ved_data.robot.embodiment import RobotEmbodiment, RobotFrame
from ved_data.stages.canonical import gripper_geometry

logger = logging.getLogger(__name__)

# Deployment mode -> the training variant whose frames it makes (the paper's Tab. "masking").
DEPLOY_MODES = {"mask_cer": "mask+cer", "cer_only": "cer", "vanilla": "vanilla"}


@dataclass(frozen=True)
class DeploySettings:
    """The training export's settings a live observation must match."""

    recipe: Recipe
    cer_design: str
    with_state: bool
    with_depth: bool

    @classmethod
    def from_dataset(cls, dataset_root: Path | str) -> "DeploySettings":
        path = Path(dataset_root) / PROVENANCE_FILE
        if not path.is_file():
            raise DatasetFormatError(f"{dataset_root}: not a ved-data dataset (no {PROVENANCE_FILE})")
        provenance = json.loads(path.read_text())
        info = json.loads((Path(dataset_root) / "meta" / "info.json").read_text())
        camera_key = provenance["recipe"]["export"]["camera_key"]
        return cls(
            recipe=recipe_from_dict(provenance["recipe"], source=str(path)),
            cer_design=provenance["cer_design"],
            with_state=provenance.get("state", "none") != "none",
            with_depth=f"observation.images.{camera_key}_depth" in info.get("features", {}),
        )


class LiveCanonicalizer:
    """Canonicalize a live robot's observations as the training export would.

    Args:
        settings: the training export's settings (`DeploySettings.from_dataset`), or a recipe.
        intrinsics: the deployment camera.
        mode: ``mask_cer`` (rendered robot mask + CER), ``cer_only`` or ``vanilla`` (the plain cloud).
        robot: the robot (default: the recipe's `[robot]` section); needed to pose the CER from
            joints and to render the mask.
        background: (H, W, 3) uint8 robot-free view of the scene, used (where `seen`) to fill the
            robot's pixels in the canonical view; None inpaints them.
    """

    def __init__(
        self,
        settings: DeploySettings | Recipe,
        intrinsics: CameraIntrinsics,
        mode: str = "mask_cer",
        robot: RobotEmbodiment | None = None,
        background: np.ndarray | None = None,
        seen: np.ndarray | None = None,
    ):
        if isinstance(settings, Recipe):
            settings = DeploySettings(settings, settings.cer.design, with_state=False, with_depth=False)
        if mode not in DEPLOY_MODES:
            raise ValueError(f"unknown deployment mode {mode!r}; choose one of {', '.join(DEPLOY_MODES)}")
        self.settings, self.intrinsics, self.mode = settings, intrinsics, mode
        recipe = settings.recipe
        workspace = WorkspaceBox(tuple(recipe.workspace.min), tuple(recipe.workspace.max))
        self.frame_settings = FrameSettings.for_variant(
            DEPLOY_MODES[mode], workspace, recipe.cloud.voxel_size, settings.cer_design,
            gripper_geometry(recipe), settings.with_depth,
        )
        self._robot = robot
        self.background = background
        self.seen = seen if seen is not None or background is None else np.ones(intrinsics.shape, dtype=bool)

    @classmethod
    def from_dataset(cls, dataset_root: Path | str, intrinsics: CameraIntrinsics, mode: str = "mask_cer", **kwargs: Any) -> "LiveCanonicalizer":
        """A canonicalizer with the settings the dataset was exported with."""
        return cls(DeploySettings.from_dataset(dataset_root), intrinsics, mode, **kwargs)

    @property
    def robot(self) -> RobotEmbodiment:
        if self._robot is None:
            self._robot = RobotEmbodiment(robot_config(getattr(self.settings.recipe, "robot", None)))
        return self._robot

    def robot_frame(self, joints: np.ndarray, T_cam_base: np.ndarray | None = None, with_parts: bool = True) -> RobotFrame:
        """The robot at `joints`: CER pose, width and (`with_parts`) convex parts in the camera."""
        return self.robot.frame(joints, T_cam_base, with_parts)

    def __call__(
        self,
        color: np.ndarray,
        depth_m: np.ndarray,
        joints: np.ndarray | None = None,
        *,
        T_cam_base: np.ndarray | None = None,
        tcp_pose: np.ndarray | None = None,
        width: float | None = None,
        mask: np.ndarray | None = None,
        seed: int = 0,
    ) -> dict[str, np.ndarray]:
        """The canonical observation of one frame, keyed as the training dataset's features.

        The robot state is either `joints` (forward kinematics gives the CER pose and width, and the
        mask is rendered), or a recorded `tcp_pose` (4x4 CER pose in the camera) and `width` (then
        ``mask_cer`` needs `mask`). A given `mask` replaces the rendered one. `seed` picks the scene
        points kept when the cloud exceeds the dataset's size (the export seeds with the frame's
        global index).
        """
        settings = self.frame_settings
        robot_frame = None
        if joints is not None:
            robot_frame = self.robot_frame(joints, T_cam_base, with_parts=settings.remove_embodiment and mask is None)
            tcp_pose, width = robot_frame.T_cam_gripper, robot_frame.width
        if tcp_pose is None or width is None:
            raise RobotError("the robot state is needed: joint positions, or a TCP pose and a gripper width")
        if settings.remove_embodiment and mask is None:
            if robot_frame is None:
                raise RobotError("mask_cer with a recorded TCP pose needs the robot mask (pass mask=, or joints)")
            mask = self.robot.mask(robot_frame, self.intrinsics, depth_m)
        frame = canonicalize_frame(color, depth_m, self.intrinsics, mask, tcp_pose, width, settings,
                                   self.background, self.seen)
        flat, labels, _ = pack_cloud(frame.points, frame.labels, self.settings.recipe.export.num_points, seed=seed)
        state = pose_to_action(np.asarray(tcp_pose, dtype=np.float64), np.asarray(width, dtype=np.float64))
        depth_view_mm = depth_to_mm(frame.view_depth) if frame.view_depth is not None else None
        return observation_features(flat, labels, frame.view, state, self.settings.recipe.export.camera_key,
                                    self.settings.with_state, depth_view_mm)

