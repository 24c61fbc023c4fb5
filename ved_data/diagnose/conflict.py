"""Cue-conflict observations o(i→j) = (E_j, S_i), composited from an exported dataset.

The paper re-captures them physically (real world) or re-renders them (simulation). We have
one recording per frame, so we composite: the scene of frame i (label-1 points, in their order)
with the CER of frame j rebuilt at frame j's pose and width (`cer_points`), packed as the export
packs; `cer.pose`, `cer.width` and `observation.state` are frame j's. The RGB view, when asked
for, is frame i's view with its own CER painted over from the episode's CER-free median and the
CER of frame j drawn (copy-paste artefacts possible; see `ved_data.augment.render`). The scene of
frame i still carries what the removed hand left (e.g. an unfilled hole where it was), which a
physical re-capture would not.

The observation dict holds only what a policy may see: the cloud, the CER pose/width, the
state, the views and the task text — never the phase, indices or actions.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ved_data.augment.config import DatasetGeometry
from ved_data.augment.render import hwc_uint8_to_chw_float
from ved_data.augment.transform import replace_cer_points
from ved_data.augment.views import EpisodeViews, frame_cer
from ved_data.diagnose.metrics import PAPER_LAMBDA_R_M_PER_RAD, action_distance
from ved_data.export.frame_table import FrameTable

logger = logging.getLogger(__name__)

# Pair selection defaults (our choices; the paper says only "sufficiently distinct").
DEFAULT_MIN_ACTION_DISTANCE_M = 0.05
DEFAULT_MIN_EMBODIMENT_MOTION_M = 1e-3
PAPER_PAIRS_PER_STAGE_PAIR = 20


@dataclass(frozen=True)
class ConflictPair:
    """One cue-conflict: task state from table row `task_row` (phase i), embodiment from `embodiment_row` (phase j)."""

    task_row: int
    embodiment_row: int


def candidate_rows(table: FrameTable, phase: int, min_motion: float, lambda_r: float) -> np.ndarray:
    """Rows of `phase` that can serve as either reference: not the last of an episode, and moving.

    A frame whose demonstrated action does not move its CER (d(s, a) < `min_motion`) — e.g. an
    episode's last frame, whose action is a hold — offers no progress to measure toward it.
    """
    moving = action_distance(table.states, table.actions, lambda_r) >= min_motion
    return np.flatnonzero((table.phase == phase) & ~table.is_last_of_episode() & moving)


def select_pairs(
    table: FrameTable,
    phase_i: int,
    phase_j: int,
    n_pairs: int = PAPER_PAIRS_PER_STAGE_PAIR,
    seed: int = 0,
    min_action_distance: float = DEFAULT_MIN_ACTION_DISTANCE_M,
    min_motion: float = DEFAULT_MIN_EMBODIMENT_MOTION_M,
    lambda_r: float = PAPER_LAMBDA_R_M_PER_RAD,
) -> list[ConflictPair]:
    """Up to `n_pairs` (row in phase i, row in phase j) pairs of the same episode, drawn deterministically.

    Only pairs whose task-implied and embodiment-implied actions differ by at least
    `min_action_distance` (d, metres) qualify, as the paper requires; fewer than `n_pairs`
    qualifying pairs are all used.
    """
    rows_i = candidate_rows(table, phase_i, min_motion, lambda_r)
    rows_j = candidate_rows(table, phase_j, min_motion, lambda_r)
    if len(rows_i) == 0 or len(rows_j) == 0:
        return []
    grid_i, grid_j = np.meshgrid(rows_i, rows_j, indexing="ij")
    grid_i, grid_j = grid_i.reshape(-1), grid_j.reshape(-1)
    same_episode = table.episode[grid_i] == table.episode[grid_j]
    distinct = action_distance(table.actions[grid_i], table.actions[grid_j], lambda_r) >= min_action_distance
    keep = np.flatnonzero(same_episode & distinct & (grid_i != grid_j))
    if len(keep) == 0:
        return []
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(phase_i), int(phase_j)]))
    chosen = np.sort(rng.choice(keep, size=min(n_pairs, len(keep)), replace=False))
    if len(keep) < n_pairs:
        logger.info("phase pair %d→%d: only %d qualifying pairs (asked for %d)", phase_i, phase_j, len(keep), n_pairs)
    return [ConflictPair(int(grid_i[c]), int(grid_j[c])) for c in chosen]


def observation(
    table: FrameTable,
    task_row: int,
    embodiment_row: int,
    geometry: DatasetGeometry,
    views: EpisodeViews | None = None,
    image_key: str | None = None,
) -> dict[str, object]:
    """The observation dict of (E_{embodiment_row}, S_{task_row}); with equal rows, the frame's own observation.

    Keys: `point_cloud` (N*6,) float32, `point_cloud_label` (N,) uint8, `cer.pose` (9,),
    `cer.width` (1,), `observation.state` (10,) when the dataset has it, `image_key` (3, H, W)
    float32 in [0, 1] when `views` is given, and `task`.
    """
    cloud, labels = table.clouds[task_row], table.labels[task_row]
    if task_row == embodiment_row:
        flat, packed = cloud.reshape(-1).copy(), labels.copy()
    else:
        cer = frame_cer(table, embodiment_row, geometry)
        flat, packed = replace_cer_points(cloud, labels, cer, labels.shape[0], seed=int(table.index[task_row]))
    state = table.states[embodiment_row].astype(np.float32)
    obs: dict[str, object] = {
        "point_cloud": flat,
        "point_cloud_label": packed,
        "cer.pose": state[:9].copy(),
        "cer.width": state[9:10].copy(),
        "task": table.dataset.meta.tasks.index[int(table.columns["task_index"][task_row])],
    }
    if "observation.state" in table.columns:
        obs["observation.state"] = state.copy()
    if views is not None and image_key is not None:
        image = views.view(task_row) if task_row == embodiment_row else views.composite(task_row, frame_cer(table, embodiment_row, geometry))
        obs[image_key] = hwc_uint8_to_chw_float(image)
    return obs
