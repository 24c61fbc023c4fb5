"""Two memorizing policies with known cue preferences, to check the cue-conflict diagnostic.

Neither is learned; both look the observation up in the dataset under diagnosis and answer with
the demonstrated action of the frame they match, and each looks at one cue only:

- `task_following` matches the *scene* (label-1 points): each frame's scene is summarised as a
  normalised occupancy histogram over the workspace (`SCENE_CELL_M` cells); the nearest frame in
  L1 wins. It never reads the CER points, the CER pose or the state, so under cue conflict it
  follows the task state: EFR 0 (by the triangle inequality, â = a_i gives ΔG ≤ 0).
- `cer_following` matches the *CER* (label-2 points): the CER of every design has a fixed number
  of points in a fixed order, so the mean distance between corresponding points compares two CER
  configurations; the nearest frame wins. It never reads the scene, so it follows the
  embodiment: EFR 1 (â = a_j gives ΔG ≥ 0, > 0 unless degenerate).

Use them as `--policy ved_data.reference_policies:task_following` (or `:cer_following`).
"""

from __future__ import annotations

import logging
from typing import Any, Callable

import numpy as np

from ved_data.diagnose.policies import PolicyContext, PolicyLoadError, policy_factory
from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE, POINT_CHANNELS

logger = logging.getLogger(__name__)

# Edge of the occupancy cells summarising a scene, metres (coarse: robust to the export's subsampling).
SCENE_CELL_M = 0.03


def _scene_histogram(xyz: np.ndarray, lo: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """(prod(dims),) float32 occupancy histogram of scene points (M, 3), normalised to sum 1."""
    cells = np.clip(np.floor((xyz - lo) / SCENE_CELL_M).astype(np.int64), 0, dims - 1)
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    histogram = np.bincount(keys, minlength=int(np.prod(dims))).astype(np.float32)
    return histogram / max(float(histogram.sum()), 1.0)


def _cloud_parts(obs: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    cloud = np.asarray(obs["point_cloud"], dtype=np.float32).reshape(-1, POINT_CHANNELS)
    labels = np.asarray(obs["point_cloud_label"]).reshape(-1)
    return cloud, labels


@policy_factory
def task_following(context: PolicyContext) -> Callable[[dict[str, Any]], np.ndarray]:
    """A policy answering with the action of the dataset frame whose scene is nearest to the observed scene."""
    table, box = context.table, context.geometry.workspace
    lo = box.min_array
    dims = np.ceil((box.max_array - lo) / SCENE_CELL_M).astype(np.int64)
    library = np.stack([_scene_histogram(table.clouds[r, table.labels[r] == LABEL_SCENE, :3], lo, dims) for r in range(len(table))])
    actions = table.actions.astype(np.float64)

    def policy(obs: dict[str, Any]) -> np.ndarray:
        cloud, labels = _cloud_parts(obs)
        query = _scene_histogram(cloud[labels == LABEL_SCENE, :3], lo, dims)
        return actions[int(np.argmin(np.abs(library - query).sum(axis=1)))]

    return policy


@policy_factory
def cer_following(context: PolicyContext) -> Callable[[dict[str, Any]], np.ndarray]:
    """A policy answering with the action of the dataset frame whose CER is nearest to the observed CER."""
    table = context.table
    counts = (table.labels == LABEL_CER).sum(axis=1)
    if len(np.unique(counts)) != 1:
        raise PolicyLoadError("cer_following needs the same number of CER points in every frame")
    library = np.stack([table.clouds[r, table.labels[r] == LABEL_CER, :3] for r in range(len(table))]).astype(np.float64)
    actions = table.actions.astype(np.float64)

    def policy(obs: dict[str, Any]) -> np.ndarray:
        cloud, labels = _cloud_parts(obs)
        cer = cloud[labels == LABEL_CER, :3].astype(np.float64)
        if cer.shape != library.shape[1:]:
            raise PolicyLoadError(f"observed CER has {len(cer)} points, the dataset's {library.shape[1]}")
        return actions[int(np.argmin(np.linalg.norm(library - cer, axis=2).mean(axis=1)))]

    return policy
