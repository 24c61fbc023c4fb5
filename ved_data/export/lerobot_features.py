"""The feature layout of a ved-data LeRobot dataset, and the fixed-size cloud packing it needs.

Point clouds vary in size per frame, but a LeRobot feature has one fixed shape, and lerobot's
episode deletion / split / merge only handle 1-D vectors. So each frame's cloud is packed into
exactly N points (CER points always kept, scene points subsampled deterministically when there
are too many, zero padding with label 0 when too few) and stored flattened as N*6 floats.

`point_cloud` and `point_cloud_label` sit outside `observation.*` on purpose: lerobot's image and
state policies take every `observation.*` vector as state, and would try to normalise a 100k-wide
vector. A point-cloud policy reads them as::

    cloud = batch["point_cloud"].reshape(B, N, 6)         # xyz (m, camera frame), rgb in [0, 1]
    valid = batch["point_cloud_label"] > 0                # 1 scene, 2 CER, 0 padding
"""

from __future__ import annotations

import numpy as np

# 10-float action/state layout (docs/conventions.md).
ACTION_NAMES = ["x", "y", "z", "r00", "r10", "r20", "r01", "r11", "r21", "width"]
CER_POSE_NAMES = ACTION_NAMES[:9]
POINT_CHANNELS = 6
LABEL_PADDING, LABEL_SCENE, LABEL_CER = 0, 1, 2
# observation.images.<cam> + this: the CER-free canonical view (export --with-background), from which
# the on-the-fly augmentation re-draws the RGB view with a moved CER.
BACKGROUND_SUFFIX = "_background"


def dataset_features(
    num_points: int,
    image_shape: tuple[int, int, int],
    camera_key: str,
    with_state: bool,
    with_depth: bool = False,
    keep_original_views: bool = False,
    with_background: bool = False,
) -> dict[str, dict]:
    """LeRobot `features` for a ved-data export."""
    height, width, _ = image_shape
    features: dict[str, dict] = {
        f"observation.images.{camera_key}": {
            "dtype": "video",
            "shape": (height, width, 3),
            "names": ["height", "width", "channels"],
        },
        "action": {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": ACTION_NAMES},
        "point_cloud": {"dtype": "float32", "shape": (num_points * POINT_CHANNELS,), "names": None},
        "point_cloud_label": {"dtype": "uint8", "shape": (num_points,), "names": None},
        "cer.pose": {"dtype": "float32", "shape": (len(CER_POSE_NAMES),), "names": CER_POSE_NAMES},
        "cer.width": {"dtype": "float32", "shape": (1,), "names": ["width"]},
        "phase": {"dtype": "int64", "shape": (1,), "names": None},
        "recovery_eligible": {"dtype": "bool", "shape": (1,), "names": None},
    }
    if with_state:
        features["observation.state"] = {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": ACTION_NAMES}
    if with_depth:
        features[f"observation.images.{camera_key}_depth"] = {
            "dtype": "video",
            "shape": (height, width, 1),
            "names": ["height", "width", "channels"],
            "info": {"is_depth_map": True},
        }
    if with_background:
        features[f"observation.images.{camera_key}{BACKGROUND_SUFFIX}"] = {
            "dtype": "video",
            "shape": (height, width, 3),
            "names": ["height", "width", "channels"],
        }
    if keep_original_views:
        features[f"original.images.{camera_key}"] = {
            "dtype": "video",
            "shape": (height, width, 3),
            "names": ["height", "width", "channels"],
        }
    return features


def pack_cloud(points: np.ndarray, labels: np.ndarray, num_points: int, seed: int) -> tuple[np.ndarray, np.ndarray, bool]:
    """Pack one frame's cloud into exactly `num_points` rows.

    Args:
        points: (M, 6) float32 xyz + rgb.
        labels: (M,) uint8, LABEL_SCENE or LABEL_CER.
        num_points: N.
        seed: makes the subsample deterministic per frame (use the global frame index).

    Returns:
        flat (N*6,) float32, packed labels (N,) uint8, and whether scene points were dropped.
    """
    if points.ndim != 2 or points.shape[1] != POINT_CHANNELS or len(points) != len(labels):
        raise ValueError(f"points must be (M, {POINT_CHANNELS}) with M labels, got {points.shape} and {labels.shape}")
    cer = np.flatnonzero(labels == LABEL_CER)
    scene = np.flatnonzero(labels != LABEL_CER)
    room = max(num_points - len(cer), 0)
    subsampled = len(scene) > room
    if subsampled:
        rng = np.random.default_rng(seed)
        scene = np.sort(rng.choice(scene, size=room, replace=False))
    keep = np.concatenate([scene, cer[:num_points]])
    packed = np.zeros((num_points, POINT_CHANNELS), dtype=np.float32)
    packed_labels = np.zeros((num_points,), dtype=np.uint8)
    packed[: len(keep)] = points[keep]
    packed_labels[: len(keep)] = labels[keep]
    return packed.reshape(-1), packed_labels, subsampled


def unpack_cloud(flat: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse view of `pack_cloud` for one frame: the valid (M', 6) points and their labels."""
    points = np.asarray(flat).reshape(-1, POINT_CHANNELS)
    labels = np.asarray(labels).reshape(-1)
    valid = labels != LABEL_PADDING
    return points[valid], labels[valid]


def observation_features(
    flat_cloud: np.ndarray,
    packed_labels: np.ndarray,
    view: np.ndarray,
    state: np.ndarray,
    camera_key: str,
    with_state: bool,
    depth_view_mm: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """The observation part of one frame, keyed as in `dataset_features`: what the export writes and
    what the live canonicalizer (`ved_data.deploy`) hands a policy.

    Args:
        flat_cloud, packed_labels: `pack_cloud`'s output.
        view: (H, W, 3) uint8 canonical RGB view.
        state: (10,) float32 CER pose + width (`pose_to_action` layout).
        depth_view_mm: (H, W) uint16 canonical depth view, when the dataset has one.
    """
    state = np.asarray(state, dtype=np.float32)
    features: dict[str, np.ndarray] = {
        f"observation.images.{camera_key}": view,
        "point_cloud": flat_cloud,
        "point_cloud_label": packed_labels,
        "cer.pose": state[:9],
        "cer.width": state[9:10],
    }
    if with_state:
        features["observation.state"] = state
    if depth_view_mm is not None:
        features[f"observation.images.{camera_key}_depth"] = depth_view_mm[:, :, None]
    return features
