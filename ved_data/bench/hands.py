"""`ved-data bench hands`: detection, 2-D/3-D landmark accuracy, mask IoU, arm coverage and held-object
loss on generated episodes, overall and per hard condition.

Definitions (so the benchmark measures the pipeline, not a definition mismatch):
- detection: a frame counts as detected when the acting hand's 2-D landmarks were found.
- landmark_px: 2-D distance of each of the 21 landmarks to the projected ground-truth keypoint.
- grasp_point_mm: 3-D distance of the lifted grasp point (midpoint of the thumb-tip and index-tip
  landmarks, which lifting returns as surface points) to the midpoint of the ground-truth tip
  surface points, on frames the hands stage marks valid.
- keypoints_mm: 3-D distance of all 21 lifted landmarks to the ground-truth keypoints (joint
  centres, fingertips on the surface), valid frames.
- mask_iou: the masks stage's (dilated) mask against the ground-truth embodiment mask dilated by
  the same kernel, on frames with a detected hand.
- arm_coverage: share of the ground-truth hand + forearm pixels (undilated) inside the masks
  stage's mask, on every frame that shows at least MIN_TRUTH_PX of them, detected or not (a
  missed hand is a missed arm); forearm_coverage: the same on the forearm part alone.
- object_masked: share of the held object's ground-truth pixels inside the mask, on frames of
  the grasp, transport and release phases that show at least MIN_TRUTH_PX of the object.
  Needs ground_truth/pixels.npz, so the bundled example (written without it) does not count.
  object_in_dilated_truth: the same share for the ground-truth mask dilated by the recipe's
  kernel, i.e. what a perfect mask with the paper's dilation would still take off the object.

Groups: `plain` (the generated episodes of the benchmark before hard conditions existed, same
seeds), `example` (examples/raw), one group per hard condition of ved_data.synth.conditions and
`all_conditions` (all at once). Figures of a group are keyed `<group>.<figure>`; unprefixed
figures are over every episode.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ved_data import artifacts
from ved_data.bench.synthetic import ALL_CONDITIONS, load_ground_truth, percentile_figures, run_benchmark
from ved_data.recipe import load_recipe
from ved_data.synth.conditions import CONDITION_NAMES
from ved_data.synth.episode import PHASE_GRASP, PHASE_RELEASE, PHASE_TRANSPORT
from ved_data.workspace import read_manifest

THUMB_TIP, INDEX_TIP = 4, 8


def _dilate(mask: np.ndarray, size: int) -> np.ndarray:
    if size <= 1:
        return mask
    kernel = np.ones((size, size), np.uint8)
    return np.stack([cv2.dilate(m.astype(np.uint8), kernel).astype(bool) for m in mask])


MIN_TRUTH_PX = 20
"""A frame counts for a coverage figure when its ground truth shows at least this many pixels."""
HOLDING_PHASES = (PHASE_GRASP, PHASE_TRANSPORT, PHASE_RELEASE)
GROUP_FIGURES = ("detection_rate", "grasp_point_mm_median", "grasp_point_mm_p90", "mask_iou_median",
                 "arm_coverage_median", "arm_coverage_p10", "forearm_coverage_median",
                 "object_masked_median", "object_masked_p90", "object_in_dilated_truth_median")
"""The figures reported per group (all of them are reported overall)."""


def _share_inside(predicted: np.ndarray, truth: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(F,) share of each selected frame's truth pixels that the predicted mask covers."""
    inside = (predicted[frames] & truth[frames]).sum(axis=(1, 2))
    return inside / np.maximum(truth[frames].sum(axis=(1, 2)), 1)


def _group(truth) -> str:
    names = truth.conditions
    if names is None:
        return "example"
    if not names:
        return "plain"
    return ALL_CONDITIONS if set(names) == set(CONDITION_NAMES) else "+".join(names)


def _episode_scores(folder: Path, episode, dilation_px: int) -> tuple[str, dict[str, np.ndarray]]:
    """The episode's group and its per-frame (or per-landmark) error arrays keyed by figure name."""
    truth = load_ground_truth(folder)
    hands_dir, _ = episode.artifact("hands")
    masks_dir, _ = episode.artifact("masks")
    table = artifacts.load_table(hands_dir / artifacts.LANDMARKS_TABLE)
    masks = artifacts.load_masks(masks_dir / artifacts.MASKS_FILE)
    detected = np.isfinite(table["landmarks_px"]).all(axis=(1, 2))
    valid = table["valid"].astype(bool)
    lifted = table["landmarks_cam"].astype(np.float64)
    grasp = 0.5 * (lifted[:, THUMB_TIP] + lifted[:, INDEX_TIP])
    truth_mask = _dilate(truth.mask, dilation_px)
    inter = (masks & truth_mask).sum(axis=(1, 2))
    union = (masks | truth_mask).sum(axis=(1, 2))
    shown = truth.mask.sum(axis=(1, 2)) >= MIN_TRUTH_PX
    scores = {
        "detected": detected,
        "landmark_px": np.linalg.norm(table["landmarks_px"][detected] - truth.keypoints_2d[detected], axis=-1).ravel(),
        "grasp_point_mm": 1e3 * np.linalg.norm(grasp[valid] - truth.grasp_point[valid], axis=-1),
        "keypoints_mm": 1e3 * np.linalg.norm(lifted[valid] - truth.keypoints_cam[valid], axis=-1).ravel(),
        "mask_iou": (inter / np.maximum(union, 1))[detected],
        "arm_coverage": _share_inside(masks, truth.mask, np.flatnonzero(shown)),
        "forearm_coverage": np.array([]),
        "object_masked": np.array([]),
        "object_in_dilated_truth": np.array([]),
    }
    if truth.pixels is not None:
        forearm = truth.pixels["forearm_mask"]
        scores["forearm_coverage"] = _share_inside(masks, forearm, np.flatnonzero(forearm.sum(axis=(1, 2)) >= MIN_TRUTH_PX))
        obj = truth.pixels["object_mask"]
        holding = np.isin(truth.phase, HOLDING_PHASES) & (obj.sum(axis=(1, 2)) >= MIN_TRUTH_PX)
        scores["object_masked"] = _share_inside(masks, obj, np.flatnonzero(holding))
        scores["object_in_dilated_truth"] = _share_inside(truth_mask, obj, np.flatnonzero(holding))
    return _group(truth), scores


def _figures(scores: list[dict[str, np.ndarray]]) -> dict[str, float]:
    """The benchmark's figures over the given episodes' scores."""
    joined = {key: np.concatenate([s[key] for s in scores]) for key in scores[0]}
    figures = {"frames": int(len(joined["detected"])),
               "detection_rate": float(joined["detected"].mean()) if len(joined["detected"]) else float("nan")}
    for name in ("landmark_px", "grasp_point_mm", "keypoints_mm", "mask_iou", "object_masked", "object_in_dilated_truth"):
        figures.update(percentile_figures(name, joined[name]))
    for name in ("arm_coverage", "forearm_coverage"):
        figures.update(percentile_figures(name, joined[name], tail=10))
    return figures


def evaluate_hands(folders: list[Path], report, dilation_px: int) -> dict[str, Any]:
    per_episode: dict[str, list[dict[str, np.ndarray]]] = {}
    stage_seconds: dict[str, float] = {}
    for episode in report.episodes:
        folder = next(f for f in folders if f.name == episode.episode)
        group, scores = _episode_scores(folder, episode, dilation_px)
        per_episode.setdefault(group, []).append(scores)
        for stage in ("hands", "masks"):
            manifest = read_manifest(episode.artifact(stage)[0]) or {}
            stage_seconds[stage] = stage_seconds.get(stage, 0.0) + float(manifest.get("seconds", 0.0))
    everything = [s for group in per_episode.values() for s in group]
    figures: dict[str, Any] = {"episodes": len(report.episodes)}
    figures.update(_figures(everything))
    for stage, seconds in stage_seconds.items():
        figures[f"{stage}_ms_per_frame"] = 1e3 * seconds / max(figures["frames"], 1)
    for group in sorted(per_episode):
        group_figures = _figures(per_episode[group])
        figures[f"{group}.episodes"] = len(per_episode[group])
        figures.update({f"{group}.{name}": group_figures[name] for name in GROUP_FIGURES})
    return figures


def bench_hands(
    episodes: int = 4, frames: int = 36, depth_noise: bool = True, seed: int = 0, fps: float = 10.0,
    include_example: Path | None = None, workdir: Path | None = None, condition_episodes: int = 1,
) -> dict[str, Any]:
    """Render `episodes` varied sequences (noise on by default) and `condition_episodes` per hard
    condition group (6 groups), run hands + masks, score them."""
    dilation = int(load_recipe("pour_balls").masks.get("dilation_px", 10))
    return run_benchmark(
        ["hands", "masks"], lambda folders, report: evaluate_hands(folders, report, dilation),
        episodes, frames, depth_noise, seed, fps, include_example, workdir, condition_episodes,
    )
