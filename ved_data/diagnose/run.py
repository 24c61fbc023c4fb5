"""The cue-conflict diagnostic over phase pairs: observations, predictions, EFR and the sanity check.

For each ordered phase pair (i, j) with qualifying frame pairs (`select_pairs`), the policy sees
o(i→j) and, as the paper's sanity check, the unconflicted o_i and o_j. With s = the CER pose of
o(i→j) (frame j's), a_i = frame i's demonstrated action, a_j = frame j's, â = the prediction:
G_E, G_T, ΔG and EFR as in `ved_data.diagnose.metrics`. The report is JSON-ready.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ved_data.augment.config import dataset_geometry, load_provenance
from ved_data.augment.render import hwc_uint8_to_chw_float
from ved_data.augment.views import EpisodeViews, load_episode_views
from ved_data.diagnose.conflict import (
    DEFAULT_MIN_ACTION_DISTANCE_M,
    DEFAULT_MIN_EMBODIMENT_MOTION_M,
    PAPER_PAIRS_PER_STAGE_PAIR,
    observation,
    select_pairs,
)
from ved_data.diagnose.metrics import PAPER_LAMBDA_R_M_PER_RAD, action_distance, embodiment_following_rate, progress_gains
from ved_data.diagnose.policies import Policy, PolicyContext, first_action, load_policy
from ved_data.errors import VedError
from ved_data.export.frame_table import load_frame_table
from ved_data.retarget.phases import Phase

logger = logging.getLogger(__name__)

RGB_MODES = ("none", "keep", "composite")


class DiagnosticConfig(BaseModel):
    """Settings of `run_diagnostic` (paper defaults where the paper gives one)."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    n_pairs: int = Field(default=PAPER_PAIRS_PER_STAGE_PAIR, ge=1)
    """Cue-conflict observations per phase pair (paper N = 20)."""
    seed: int = 0
    """Seed of the pair sampling."""
    lambda_r: float = Field(default=PAPER_LAMBDA_R_M_PER_RAD, ge=0)
    """Rotation weight of d, m/rad (paper 0.06)."""
    min_action_distance: float = Field(default=DEFAULT_MIN_ACTION_DISTANCE_M, ge=0)
    """Only frame pairs whose a_i and a_j are at least this far apart (d, m) are used."""
    min_motion: float = Field(default=DEFAULT_MIN_EMBODIMENT_MOTION_M, ge=0)
    """Frames whose own action moves the CER less than this (d, m) are not used."""
    phase_pairs: tuple[tuple[int, int], ...] | None = None
    """Ordered (i, j) phase pairs to test; None = every ordered pair of distinct phases."""
    rgb: str = "none"
    """The canonical view in the observation: none | keep (frame i's view, CER unmoved) | composite."""


@dataclass
class PairResult:
    """Per-conflict numbers of one phase pair (arrays over its N conflicts)."""

    phase_i: int
    phase_j: int
    task_rows: np.ndarray
    embodiment_rows: np.ndarray
    g_e: np.ndarray
    g_t: np.ndarray
    delta_g: np.ndarray
    sanity_task: np.ndarray  # d(π(o_i), a_i)
    sanity_embodiment: np.ndarray  # d(π(o_j), a_j)

    def summary(self) -> dict[str, Any]:
        return {
            "phase_i": self.phase_i, "phase_j": self.phase_j,
            "phase_i_name": Phase(self.phase_i).name.lower(), "phase_j_name": Phase(self.phase_j).name.lower(),
            "n": int(len(self.delta_g)),
            "efr": embodiment_following_rate(self.delta_g),
            "mean_delta_g": float(np.mean(self.delta_g)), "mean_g_e": float(np.mean(self.g_e)), "mean_g_t": float(np.mean(self.g_t)),
            "sanity_mean_d_task": float(np.mean(self.sanity_task)), "sanity_mean_d_embodiment": float(np.mean(self.sanity_embodiment)),
            "pairs": [
                {"task_row": int(a), "embodiment_row": int(b), "delta_g": float(g)}
                for a, b, g in zip(self.task_rows, self.embodiment_rows, self.delta_g)
            ],
        }


def run_diagnostic(dataset_root: Path | str, policy_spec: str | Policy, config: DiagnosticConfig | None = None, repo_id: str | None = None) -> dict[str, Any]:
    """EFR per phase pair for one policy on one ved-data dataset (JSON-ready report)."""
    config = config or DiagnosticConfig()
    if config.rgb not in RGB_MODES:
        raise VedError(f"rgb must be one of {', '.join(RGB_MODES)}, got {config.rgb!r}")
    root = Path(dataset_root)
    geometry = dataset_geometry(load_provenance(root))
    table = load_frame_table(root, repo_id)
    context = PolicyContext(root, table, geometry)
    policy = load_policy(policy_spec, context) if isinstance(policy_spec, str) else policy_spec
    image_key = f"observation.images.{geometry.camera_key}"
    phases = sorted(int(p) for p in np.unique(table.phase))
    pairs = config.phase_pairs or tuple((i, j) for i, j in itertools.permutations(phases, 2))
    views: dict[int, EpisodeViews] = {}
    cache: dict[int, np.ndarray] = {}

    def episode_views(row: int) -> EpisodeViews | None:
        if config.rgb == "none":
            return None
        episode = int(table.episode[row])
        if episode not in views:
            views[episode] = load_episode_views(table, episode, geometry, image_key)
        return views[episode]

    def predict(task_row: int, embodiment_row: int) -> np.ndarray:
        ep_views = episode_views(task_row)
        composite = ep_views if config.rgb == "composite" else None
        obs = observation(table, task_row, embodiment_row, geometry, composite, image_key)
        if config.rgb == "keep" and ep_views is not None:  # frame i's view, its CER left where it was
            obs[image_key] = hwc_uint8_to_chw_float(ep_views.view(task_row))
        return first_action(policy(obs))

    def unconflicted(row: int) -> np.ndarray:
        if row not in cache:
            cache[row] = predict(row, row)
        return cache[row]

    results: list[PairResult] = []
    skipped: list[dict[str, Any]] = []
    for phase_i, phase_j in pairs:
        chosen = select_pairs(table, phase_i, phase_j, config.n_pairs, config.seed, config.min_action_distance, config.min_motion, config.lambda_r)
        if not chosen:
            skipped.append({"phase_i": phase_i, "phase_j": phase_j, "reason": "no same-episode frame pair with distinct actions"})
            continue
        rows_i = np.array([p.task_row for p in chosen])
        rows_j = np.array([p.embodiment_row for p in chosen])
        a_hat = np.stack([predict(p.task_row, p.embodiment_row) for p in chosen])
        s, a_i, a_j = table.states[rows_j], table.actions[rows_i], table.actions[rows_j]
        g_e, g_t, delta_g = progress_gains(s, a_hat, a_i, a_j, config.lambda_r)
        sanity_i = action_distance(np.stack([unconflicted(int(r)) for r in rows_i]), a_i, config.lambda_r)
        sanity_j = action_distance(np.stack([unconflicted(int(r)) for r in rows_j]), a_j, config.lambda_r)
        results.append(PairResult(phase_i, phase_j, rows_i, rows_j, g_e, g_t, delta_g, sanity_i, sanity_j))
        logger.info("phase %d→%d: EFR %.2f over %d conflicts", phase_i, phase_j, embodiment_following_rate(delta_g), len(chosen))
    all_delta = np.concatenate([r.delta_g for r in results]) if results else np.zeros(0)
    return {
        "dataset": str(root.resolve()),
        "policy": policy_spec if isinstance(policy_spec, str) else getattr(policy_spec, "__name__", repr(policy_spec)),
        "config": config.model_dump(mode="json"),
        "rgb_note": "composited from the exported views (the paper re-captures physically); copy-paste artefacts possible" if config.rgb == "composite" else None,
        "efr_overall": embodiment_following_rate(all_delta),
        "pairs": [r.summary() for r in results],
        "skipped_pairs": skipped,
    }
