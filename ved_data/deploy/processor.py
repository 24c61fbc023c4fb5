"""The live canonicalizer as a step of LeRobot's processor pipelines (`lerobot.processor`).

A LeRobot robot's `get_observation()` gives `{camera}` (H, W, 3) uint8, `{camera}_depth` (H, W, 1)
uint16 mm when the camera records depth, and one `{joint}.pos` float per motor. This step turns
that into the canonical observation the policy was trained on (keys as in the training dataset:
`observation.images.<key>`, `point_cloud`, `point_cloud_label`, `cer.pose`, `cer.width`,
`observation.state`), so a robot loop needs a few lines::

    from lerobot.processor import RobotProcessorPipeline
    from lerobot.processor.converters import observation_to_transition, transition_to_observation
    from ved_data.deploy.processor import CanonicalizeObservationStep

    canonicalize = RobotProcessorPipeline(
        steps=[CanonicalizeObservationStep(dataset="path/to/training/dataset", T_cam_base=extrinsics)],
        to_transition=observation_to_transition, to_output=transition_to_observation)
    observation = canonicalize(robot.get_observation())

The step is registered under `ved_data/canonicalize`, and its config (`get_config`) is plain
data, so a saved pipeline names it and rebuilds it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.configs.types import FeatureType, PipelineFeatureType, PolicyFeature
from lerobot.processor.pipeline import ObservationProcessorStep, ProcessorStepRegistry

from ved_data.deploy.canonicalizer import DeploySettings, LiveCanonicalizer
from ved_data.geometry.camera import CameraIntrinsics
from ved_data.robot.config import RobotError

DEPTH_SUFFIX = "_depth"
JOINT_SUFFIX = ".pos"


@ProcessorStepRegistry.register(name="ved_data/canonicalize")
@dataclass
class CanonicalizeObservationStep(ObservationProcessorStep):
    """Canonicalize a robot observation as the training dataset `dataset` was made.

    Attributes:
        dataset: the training dataset's root (its settings are read from `meta/ved_data.json`).
        mode: ``mask_cer`` (rendered robot mask + CER), ``cer_only`` or ``vanilla``.
        camera: the robot observation's colour key; depth is `camera + "_depth"`.
        depth_scale: metres per depth unit (RealSense through lerobot: millimetres).
        intrinsics: fx, fy, cx, cy, width, height of the camera (default: the dataset's camera).
        T_cam_base: 4x4 robot base pose in the camera (default: the recipe's `robot.T_cam_base`).
        joint_keys: observation keys of the URDF's actuated joints, in URDF order
            (default: `<joint>.pos` per joint name).
        background: a robot-free colour image (.png) of the scene for the canonical view's fill.
        drop_raw: remove the raw camera images from the observation.
    """

    dataset: str
    mode: str = "mask_cer"
    camera: str = "cam"
    depth_scale: float = 0.001
    intrinsics: dict[str, float] | None = None
    T_cam_base: list[list[float]] | None = None
    joint_keys: list[str] | None = None
    background: str | None = None
    drop_raw: bool = True
    _live: LiveCanonicalizer | None = field(default=None, init=False, repr=False)

    def _canonicalizer(self) -> LiveCanonicalizer:
        if self._live is None:
            settings = DeploySettings.from_dataset(self.dataset)
            camera = self.intrinsics or _dataset_camera(self.dataset)
            intrinsics = CameraIntrinsics(int(camera["width"]), int(camera["height"]), float(camera["fx"]),
                                          float(camera["fy"]), float(camera["cx"]), float(camera["cy"]))
            background = None
            if self.background is not None:
                import cv2

                image = cv2.imread(str(self.background), cv2.IMREAD_COLOR)
                if image is None:
                    raise RobotError(f"{self.background}: cannot read the background image")
                background = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
            self._live = LiveCanonicalizer(settings, intrinsics, self.mode, background=background)
        return self._live

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        live = self._canonicalizer()
        depth_key = self.camera + DEPTH_SUFFIX
        missing = [k for k in (self.camera, depth_key) if k not in observation]
        keys = self.joint_keys or [name + JOINT_SUFFIX for name in live.robot.model.joint_names]
        missing += [k for k in keys if k not in observation]
        if missing:
            raise RobotError(f"the robot observation lacks {', '.join(missing)} (it has {', '.join(sorted(observation))})")
        color = np.asarray(observation[self.camera], dtype=np.uint8)
        depth = np.asarray(observation[depth_key]).reshape(color.shape[:2]).astype(np.float32) * np.float32(self.depth_scale)
        joints = np.asarray([float(observation[k]) for k in keys])
        T_cam_base = np.asarray(self.T_cam_base, dtype=np.float64) if self.T_cam_base is not None else None
        canonical = live(color, depth, joints, T_cam_base=T_cam_base)
        out = {k: v for k, v in observation.items() if not (self.drop_raw and k in (self.camera, depth_key))}
        out.update(canonical)
        return out

    def get_config(self) -> dict[str, Any]:
        return {"dataset": str(self.dataset), "mode": self.mode, "camera": self.camera, "depth_scale": self.depth_scale,
                "intrinsics": self.intrinsics, "T_cam_base": self.T_cam_base, "joint_keys": self.joint_keys,
                "background": self.background, "drop_raw": self.drop_raw}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        """The raw camera (and depth) replaced by the training dataset's observation features."""
        import json

        info = json.loads((Path(self.dataset) / "meta" / "info.json").read_text())
        observation = dict(features.get(PipelineFeatureType.OBSERVATION, {}))
        if self.drop_raw:
            for key in (self.camera, self.camera + DEPTH_SUFFIX):
                observation.pop(key, None)
        for key, feature in info["features"].items():
            if key.startswith("observation.") or key in ("point_cloud", "point_cloud_label", "cer.pose", "cer.width"):
                kind = FeatureType.VISUAL if feature["dtype"] in ("video", "image") else FeatureType.STATE
                shape = tuple(feature["shape"])
                if kind is FeatureType.VISUAL:
                    shape = (shape[2], shape[0], shape[1])
                observation[key] = PolicyFeature(type=kind, shape=shape)
        return {**features, PipelineFeatureType.OBSERVATION: observation}


def _dataset_camera(dataset: str) -> dict[str, float]:
    import json

    return json.loads((Path(dataset) / "meta" / "ved_data.json").read_text())["camera"]
