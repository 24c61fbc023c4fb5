"""The per-sample configuration-decorrelation transform (paper §"Configuration-Decorrelation Augmentation").

At a recovery-eligible sample, with probability p: draw ΔT, T̃ = ΔT · T (rotation about the
gripper origin, translation in the camera frame; see `AugmentConfig`), keep it only if every
pose of T̃ and of its recovery lies in the workspace and the CER at T̃ (and along the recovery)
does not come nearer than `collision_distance_m` to the scene; up to `max_tries` draws, then
the sample is returned unchanged (outcome `gave_up`). An accepted T̃ changes:

- `point_cloud` / `point_cloud_label`: label-2 (CER) points removed, `cer_points(T̃, w)` added
  (black), packed back into the fixed N with `pack_cloud` (scene first, CER last, as exported);
- `cer.pose`, `cer.width`, `observation.state`: T̃ and the unchanged width w;
- `action`, `action_is_pad`: the recovery T̃ → T_t, then the demonstration (`recovery_action_chunk`);
- `observation.images.<cam>`: re-rendered onto `observation.images.<cam>_background` when the
  dataset has that CER-free view (`canonicalize --with-background`); otherwise left as it is (the
  image still shows the CER at T_t — image policies then see no augmentation).

Everything else (task, indices, timestamps, phase, eligibility) is untouched, and so is every
non-eligible sample; with p = 0 the transform is the identity.
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from ved_data.augment.collision import any_within, crop_to_box, within_mask
from ved_data.augment.config import AugmentConfig, DatasetGeometry, as_float64
from ved_data.augment.recovery import perturb_pose, recovery_action_chunk, recovery_trajectory, sample_perturbation
from ved_data.augment.render import chw_float_to_hwc_uint8, hwc_uint8_to_chw_float, render_cer_view
from ved_data.cer import cer_points, cer_template
from ved_data.export.lerobot_features import BACKGROUND_SUFFIX, LABEL_CER, LABEL_SCENE, POINT_CHANNELS, pack_cloud
from ved_data.geometry.rotations import make_pose, rotation_from_6d

logger = logging.getLogger(__name__)


class AugmentOutcome(str, Enum):
    """What the transform did to one sample (counted by the dataset wrapper)."""

    NOT_ELIGIBLE = "not_eligible"
    SKIPPED = "skipped"  # eligible, but the p-coin said no
    AUGMENTED = "augmented"
    GAVE_UP = "gave_up"  # every one of max_tries perturbations was rejected


@dataclass(frozen=True)
class Perturbation:
    """An accepted perturbation: T̃ (4, 4), its recovery (S, 4, 4) ending at T, the CER at T̃ (K, 3), draws used."""

    T_tilde: np.ndarray
    recovery: np.ndarray
    cer: np.ndarray
    tries: int


def pose_from_cer(cer_pose: np.ndarray) -> np.ndarray:
    """(4, 4) T_cam_gripper from a `cer.pose` 9-vector (xyz + first two rotation columns)."""
    cer_pose = np.asarray(cer_pose, dtype=np.float64).reshape(-1)
    if cer_pose.shape != (9,):
        raise ValueError(f"cer.pose must have 9 values, got {cer_pose.shape}")
    return make_pose(rotation_from_6d(cer_pose[3:9]), cer_pose[:3])


class ConfigDecorrelationAugment:
    """Callable `(item, rng) -> (item, AugmentOutcome)` on LeRobot samples of a ved-data dataset.

    `item` is what `LeRobotDataset.__getitem__` returns with an action chunk (torch tensors, or
    numpy arrays); the result has the same keys, dtypes and shapes. `rejections` counts why
    perturbations were rejected (workspace, cer_outside_workspace, collision).
    """

    def __init__(self, geometry: DatasetGeometry, config: AugmentConfig | None = None) -> None:
        self.geometry = geometry
        self.config = config or AugmentConfig()
        self.image_key = f"observation.images.{geometry.camera_key}"
        self.background_key = self.image_key + BACKGROUND_SUFFIX
        self.rejections: Counter[str] = Counter()
        self._max_rotation = np.deg2rad(self.config.max_rotation_deg)

    # ------------------------------------------------------------------ geometry

    def cer_at(self, T: np.ndarray, width: float) -> np.ndarray:
        """(K, 3) float32 CER of the dataset's design at pose T (4, 4) and width."""
        g = self.geometry
        return cer_points(T, width, design=g.design, geometry=g.gripper, voxel_size=g.voxel_size)

    def rejection_reason(self, T_tilde: np.ndarray, recovery: np.ndarray, cer: np.ndarray, width: float, scene_xyz: np.ndarray) -> str | None:
        """Why a candidate T̃ (4, 4) with recovery (S, 4, 4) and CER (K, 3) is rejected, or None if it is kept."""
        box = self.geometry.workspace
        positions = np.concatenate([T_tilde[None, :3, 3], recovery[:, :3, 3]], axis=0)
        if not box.contains(positions).all():
            return "workspace"
        if self.config.require_cer_in_workspace and not box.contains(cer).all():
            return "cer_outside_workspace"
        radius = self.config.collision_distance_m
        if radius <= 0 or len(scene_xyz) == 0:
            return None
        if any_within(cer, scene_xyz, radius):
            return "collision"
        between = recovery[:-1]  # the last pose is the demonstration's own T_t
        if self.config.check_recovery_collisions and len(between):
            template = cer_template(width, self.geometry.design, self.geometry.gripper, self.geometry.voxel_size).astype(np.float64)
            moved = np.einsum("kj,sij->ski", template, between[:, :3, :3]) + between[:, None, :3, 3]
            if any_within(moved.reshape(-1, 3), scene_xyz, radius):
                return "collision"
        return None

    def obstacles(self, scene_xyz: np.ndarray, demo_cer: np.ndarray, T: np.ndarray, width: float) -> np.ndarray:
        """(M', 3) scene points a perturbation of T (4, 4) could touch: the scene (M, 3) near enough to matter.

        Cropped to the box that holds every CER the perturbation can produce (T's origin ± the
        translation radius + the CER's reach + the collision distance). With
        `ignore_points_near_demo_cer`, scene points already within the collision distance of the
        demonstrated CER `demo_cer` (K, 3) are dropped: at a recovery-eligible (contact-free) frame
        they are leftovers of the removed hand that the mask missed, not obstacles, and the
        recovery has to end at that very pose.
        """
        config = self.config
        if config.collision_distance_m <= 0:
            return scene_xyz[:0]
        template = cer_template(width, self.geometry.design, self.geometry.gripper, self.geometry.voxel_size)
        reach = float(np.linalg.norm(template, axis=1).max()) + config.max_translation_m + config.collision_distance_m
        near = crop_to_box(scene_xyz, T[:3, 3] - reach, T[:3, 3] + reach)
        if config.ignore_points_near_demo_cer and len(demo_cer):
            near = near[~within_mask(near, demo_cer, config.collision_distance_m)]
        return near

    def propose(self, T: np.ndarray, width: float, scene_xyz: np.ndarray, rng: np.random.Generator) -> Perturbation | None:
        """Draw up to `max_tries` perturbations of T (4, 4); the first accepted one, or None."""
        config = self.config
        for attempt in range(1, config.max_tries + 1):
            rotation, offset = sample_perturbation(rng, self._max_rotation, config.max_translation_m)
            T_tilde = perturb_pose(T, rotation, offset)
            recovery = recovery_trajectory(T_tilde, T, config.v_max, config.omega_max)
            cer = self.cer_at(T_tilde, width)
            reason = self.rejection_reason(T_tilde, recovery, cer, width, scene_xyz)
            if reason is None:
                return Perturbation(T_tilde, recovery, cer, attempt)
            self.rejections[reason] += 1
        return None

    # ------------------------------------------------------------------ samples

    def __call__(self, item: dict[str, Any], rng: np.random.Generator) -> tuple[dict[str, Any], AugmentOutcome]:
        if not bool(np.asarray(_numpy(item["recovery_eligible"])).reshape(-1)[0]):
            return item, AugmentOutcome.NOT_ELIGIBLE
        if not rng.uniform() < self.config.p:
            return item, AugmentOutcome.SKIPPED
        cer_pose = as_float64(item["cer.pose"]).reshape(-1)
        width = float(as_float64(item["cer.width"]).reshape(-1)[0])
        T = pose_from_cer(cer_pose)
        cloud = _numpy(item["point_cloud"]).reshape(-1, POINT_CHANNELS)
        labels = _numpy(item["point_cloud_label"]).reshape(-1)
        scene, demo_cer = split_cloud(cloud, labels)
        obstacles = self.obstacles(scene[:, :3], demo_cer[:, :3], T, width)
        perturbation = self.propose(T, width, obstacles, rng)
        if perturbation is None:
            return item, AugmentOutcome.GAVE_UP
        return self.apply(item, perturbation, width), AugmentOutcome.AUGMENTED

    def apply(self, item: dict[str, Any], perturbation: Perturbation, width: float) -> dict[str, Any]:
        """A new item with the CER, state, action chunk (and view, if possible) of an accepted perturbation."""
        out = dict(item)
        cloud = _numpy(item["point_cloud"]).reshape(-1, POINT_CHANNELS)
        labels = _numpy(item["point_cloud_label"]).reshape(-1)
        out["point_cloud"], out["point_cloud_label"] = self.replace_cer(cloud, labels, perturbation.cer, seed=_sample_seed(item))
        out["point_cloud"] = _like(item["point_cloud"], out["point_cloud"])
        out["point_cloud_label"] = _like(item["point_cloud_label"], out["point_cloud_label"])
        state = np.concatenate([_pose9(perturbation.T_tilde), [width]]).astype(np.float32)
        out["cer.pose"] = _like(item["cer.pose"], state[:9])
        out["cer.width"] = _like(item["cer.width"], state[9:10])
        if "observation.state" in item:
            out["observation.state"] = _like(item["observation.state"], state)
        demo_chunk = _numpy(item["action"]).reshape(-1, 10)
        demo_pad = _numpy(item["action_is_pad"]).reshape(-1) if "action_is_pad" in item else np.zeros(len(demo_chunk), bool)
        chunk, is_pad = recovery_action_chunk(perturbation.recovery, width, demo_chunk, demo_pad)
        last = len(perturbation.recovery) - 1
        if last < len(chunk):  # the recovery ends exactly at the sample's own stored (T_t, w_t)
            chunk[last, :9] = _numpy(item["cer.pose"]).reshape(-1)
            chunk[last, 9] = width
        out["action"] = _like(item["action"], chunk.reshape(np.shape(_numpy(item["action"]))))
        if "action_is_pad" in item:
            out["action_is_pad"] = _like(item["action_is_pad"], is_pad)
        if self.background_key in item and self.geometry.intrinsics is not None:
            background = chw_float_to_hwc_uint8(item[self.background_key])
            view = render_cer_view(background, perturbation.cer, self.geometry.intrinsics, self.geometry.voxel_size)
            out[self.image_key] = _like(item[self.image_key], hwc_uint8_to_chw_float(view))
        return out

    def replace_cer(self, cloud: np.ndarray, labels: np.ndarray, cer: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Packed (N*6,) cloud and (N,) labels with the label-2 points of `cloud` (N, 6) replaced by `cer` (K, 3)."""
        return replace_cer_points(cloud, labels, cer, len(labels), seed)


def split_cloud(cloud: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(scene rows, CER rows) of a packed (N, 6) cloud with (N,) labels.

    The export (and `replace_cer_points`) lay a cloud out as scene rows, then CER rows, then
    padding, so the two blocks are usually plain slices — a boolean gather of a 16k-row cloud
    cost ~0.2 ms per sample, a tenth of the augmentation budget. Any other layout is gathered.
    """
    n_scene = int(np.count_nonzero(labels == LABEL_SCENE))
    n_cer = int(np.count_nonzero(labels == LABEL_CER))
    if np.all(labels[:n_scene] == LABEL_SCENE) and np.all(labels[n_scene : n_scene + n_cer] == LABEL_CER):
        return cloud[:n_scene], cloud[n_scene : n_scene + n_cer]
    return cloud[labels == LABEL_SCENE], cloud[labels == LABEL_CER]


def replace_cer_points(cloud: np.ndarray, labels: np.ndarray, cer: np.ndarray, num_points: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Packed (N*6,) float32 cloud and (N,) uint8 labels: the scene of `cloud` (N, 6) plus a new CER (K, 3), black.

    Used for augmentation and for cue-conflict observations alike, so both build the cloud the
    way the export does (scene rows first, in their order, then the CER).
    """
    if cloud.ndim != 2 or cloud.shape[1] != POINT_CHANNELS or labels.shape != (len(cloud),) or np.shape(cer)[1:] != (3,):
        raise ValueError(f"replace_cer_points: expected cloud (N, 6), labels (N,), cer (K, 3); got {cloud.shape}, {labels.shape}, {np.shape(cer)}")
    scene, _ = split_cloud(cloud, labels)
    if len(scene) + len(cer) <= num_points:
        # What pack_cloud returns when nothing is subsampled (scene rows, CER rows, zero padding),
        # written in place: one pass instead of three over a 100k-float cloud.
        packed = np.zeros((num_points, POINT_CHANNELS), dtype=np.float32)
        packed_labels = np.zeros(num_points, dtype=np.uint8)
        packed[: len(scene)] = scene
        packed[len(scene): len(scene) + len(cer), :3] = cer
        packed_labels[: len(scene)] = LABEL_SCENE
        packed_labels[len(scene): len(scene) + len(cer)] = LABEL_CER
        return packed.reshape(-1), packed_labels
    cer_rows = np.zeros((len(cer), POINT_CHANNELS), dtype=np.float32)
    cer_rows[:, :3] = cer
    points = np.concatenate([scene.astype(np.float32, copy=False), cer_rows], axis=0)
    new_labels = np.concatenate([np.full(len(scene), LABEL_SCENE, np.uint8), np.full(len(cer), LABEL_CER, np.uint8)])
    flat, packed_labels, _ = pack_cloud(points, new_labels, num_points, seed=seed)
    return flat, packed_labels


def _pose9(T: np.ndarray) -> np.ndarray:
    """(9,) xyz + first two rotation columns of T (4, 4)."""
    return np.concatenate([T[:3, 3], T[:3, 0], T[:3, 1]])


def _numpy(value: Any) -> np.ndarray:
    """A tensor or array as numpy without copying when possible."""
    if hasattr(value, "detach"):
        return value.detach().cpu().numpy()
    return np.asarray(value)


def _like(original: Any, array: np.ndarray) -> Any:
    """`array` in the container, dtype and shape of `original` (torch tensor or numpy array)."""
    shape = tuple(original.shape)
    if hasattr(original, "detach"):
        import torch

        return torch.from_numpy(np.ascontiguousarray(array)).to(original.dtype).reshape(shape)
    return np.asarray(array).astype(np.asarray(original).dtype, copy=False).reshape(shape)


def _sample_seed(item: dict[str, Any]) -> int:
    """The packing seed the export used for this frame (its global index), 0 when unknown."""
    return int(np.asarray(_numpy(item["index"])).reshape(-1)[0]) if "index" in item else 0
