"""`ved-data bench hands`: detection, 2-D/3-D landmark accuracy and mask IoU on generated episodes.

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
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ved_data import artifacts
from ved_data.bench.synthetic import load_ground_truth, percentile_figures, run_benchmark
from ved_data.recipe import load_recipe
from ved_data.workspace import read_manifest

THUMB_TIP, INDEX_TIP = 4, 8


def _dilate(mask: np.ndarray, size: int) -> np.ndarray:
    if size <= 1:
        return mask
    kernel = np.ones((size, size), np.uint8)
    return np.stack([cv2.dilate(m.astype(np.uint8), kernel).astype(bool) for m in mask])


def evaluate_hands(folders: list[Path], report, dilation_px: int) -> dict[str, Any]:
    detected_total = frames_total = 0
    px_errors, grasp_errors, keypoint_errors, ious = [], [], [], []
    stage_seconds: dict[str, float] = {}
    for episode in report.episodes:
        folder = next(f for f in folders if f.name == episode.episode)
        truth = load_ground_truth(folder)
        hands_dir, _ = episode.artifact("hands")
        masks_dir, _ = episode.artifact("masks")
        table = artifacts.load_table(hands_dir / artifacts.LANDMARKS_TABLE)
        masks = artifacts.load_masks(masks_dir / artifacts.MASKS_FILE)
        detected = np.isfinite(table["landmarks_px"]).all(axis=(1, 2))
        valid = table["valid"].astype(bool)
        frames_total += len(detected)
        detected_total += int(detected.sum())
        px_errors.append(np.linalg.norm(table["landmarks_px"][detected] - truth.keypoints_2d[detected], axis=-1).ravel())
        lifted = table["landmarks_cam"].astype(np.float64)
        grasp = 0.5 * (lifted[:, THUMB_TIP] + lifted[:, INDEX_TIP])
        grasp_errors.append(1e3 * np.linalg.norm(grasp[valid] - truth.grasp_point[valid], axis=-1))
        keypoint_errors.append(1e3 * np.linalg.norm(lifted[valid] - truth.keypoints_cam[valid], axis=-1).ravel())
        truth_mask = _dilate(truth.mask, dilation_px)
        inter = (masks & truth_mask).sum(axis=(1, 2))
        union = (masks | truth_mask).sum(axis=(1, 2))
        ious.append((inter / np.maximum(union, 1))[detected])
        for stage in ("hands", "masks"):
            manifest = read_manifest(episode.artifact(stage)[0]) or {}
            stage_seconds[stage] = stage_seconds.get(stage, 0.0) + float(manifest.get("seconds", 0.0))
    figures: dict[str, Any] = {
        "episodes": len(report.episodes),
        "frames": frames_total,
        "detection_rate": detected_total / max(frames_total, 1),
    }
    figures.update(percentile_figures("landmark_px", np.concatenate(px_errors)))
    figures.update(percentile_figures("grasp_point_mm", np.concatenate(grasp_errors)))
    figures.update(percentile_figures("keypoints_mm", np.concatenate(keypoint_errors)))
    figures.update(percentile_figures("mask_iou", np.concatenate(ious)))
    for stage, seconds in stage_seconds.items():
        figures[f"{stage}_ms_per_frame"] = 1e3 * seconds / max(frames_total, 1)
    return figures


def bench_hands(
    episodes: int = 4, frames: int = 36, depth_noise: bool = True, seed: int = 0, fps: float = 10.0,
    include_example: Path | None = None, workdir: Path | None = None,
) -> dict[str, Any]:
    """Render `episodes` varied sequences (noise on by default), run hands + masks, score them."""
    dilation = int(load_recipe("pour_balls").masks.get("dilation_px", 10))
    return run_benchmark(
        ["hands", "masks"], lambda folders, report: evaluate_hands(folders, report, dilation),
        episodes, frames, depth_noise, seed, fps, include_example, workdir,
    )
