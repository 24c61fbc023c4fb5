"""`ved-data bench retarget`: gripper pose, rotation and width accuracy, jitter and lag of the filter.

Scored against the generator's gripper frames (built with the same convention from the true tip
surface points and palm). Errors are over the frames the actions stage keeps. Jitter is the mean
norm of the second difference of position (m/frame²) and of the change of angular velocity
(rad/frame²), before filtering (the raw per-frame gripper frames, valid runs only) and after.
Lag is the shift (frames) maximising the cross-correlation of filtered and true velocity.
The same jitter of the ground-truth trajectory itself (`jitter_*_truth`) is reported too: these
second differences include real motion, so `raw / truth` bounds the reduction any filter can
reach without flattening true accelerations (at 10 fps a hand reach changes speed within a few
frames, and the bound on position can fall below 3x). `jitter_error_*` apply the same measure to
the error trajectory (estimate minus truth; for rotations R_true^T R_est), which holds noise and
no motion: its reduction is what the filter does to noise alone.

Rotation errors are also split by what the camera sees (`rotation_deg_median_tips_seen`: both tip
surface points visible; `..._tip_hidden`: one hidden, mostly the thumb behind the grasped
object), because the two have different causes and remedies (see docs/retarget-accuracy.md).
`tip_hidden_fraction` is the truth's share of hidden-tip frames; `tip_unmeasured_fraction` is
the share where lifting itself judged a tip not seen (its `tip_measured` flags, the signal the
frames stage fuses the opening axis by), and `tip_visibility_agreement` how often the two agree.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ved_data import artifacts
from ved_data.bench.synthetic import load_ground_truth, percentile_figures, run_benchmark
from ved_data.geometry.rotations import geodesic_angle, matrix_to_axis_angle
from ved_data.retarget.gripper_frame import INDEX_TIP, THUMB_TIP

MAX_LAG_FRAMES = 5


def position_jitter(positions: np.ndarray) -> float:
    """Mean norm of the second difference of (T, 3) positions over finite triples."""
    second = positions[2:] - 2 * positions[1:-1] + positions[:-2]
    norms = np.linalg.norm(second, axis=1)
    return float(np.nanmean(norms)) if np.isfinite(norms).any() else float("nan")


def angular_jitter(rotations: np.ndarray) -> float:
    """Mean norm of the change of per-frame angular velocity of (T, 3, 3) rotations."""
    relative = np.einsum("tji,tjk->tik", rotations[:-1], rotations[1:])  # R_t^T R_{t+1}
    omega = matrix_to_axis_angle(relative)
    change = np.linalg.norm(omega[1:] - omega[:-1], axis=1)
    return float(np.nanmean(change)) if np.isfinite(change).any() else float("nan")


def lag_frames(estimate: np.ndarray, truth: np.ndarray) -> int:
    """Shift (frames, positive = estimate late) maximising the cross-correlation of the velocities."""
    v_est = np.diff(estimate, axis=0)
    v_true = np.diff(truth, axis=0)
    best, best_score = 0, -np.inf
    n = len(v_true)
    for shift in range(-MAX_LAG_FRAMES, MAX_LAG_FRAMES + 1):
        a = v_est[max(shift, 0): n + min(shift, 0)]
        b = v_true[max(-shift, 0): n - max(shift, 0)]
        score = float(np.sum(a * b))
        if score > best_score:
            best, best_score = shift, score
    return best


def rotation_error_path(rotations: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(T, 3, 3) error rotations R_true^T R_est: constant when the estimate is off by a fixed
    rotation, so their jitter is noise only."""
    return np.einsum("tji,tjk->tik", truth, rotations)


def evaluate_retarget(folders: list[Path], report) -> dict[str, Any]:
    t_err, r_err, w_err, tips_seen, tips_measured = [], [], [], [], []
    jitter_raw_p, jitter_f_p, jitter_raw_r, jitter_f_r, lags = [], [], [], [], []
    jitter_true_p, jitter_true_r = [], []
    error_jitter = {"raw_p": [], "f_p": [], "raw_r": [], "f_r": []}
    for episode in report.episodes:
        if episode.failed is not None:
            continue
        truth = load_ground_truth(next(f for f in folders if f.name == episode.episode))
        actions = artifacts.load_table(episode.artifact("actions")[0] / artifacts.ACTIONS_TABLE)
        raw = artifacts.load_table(episode.artifact("frames")[0] / artifacts.GRIPPER_TABLE)
        kept = actions["kept"].astype(bool)
        pose, true_pose = actions["pose"][kept], truth.T_cam_gripper[kept]
        t_err.append(1e3 * np.linalg.norm(pose[:, :3, 3] - true_pose[:, :3, 3], axis=1))
        r_err.append(np.degrees(geodesic_angle(pose[:, :3, :3], true_pose[:, :3, :3])))
        tips_seen.append(truth.tip_surface_visible[kept].all(axis=1))
        hands = artifacts.load_table(episode.artifact("hands")[0] / artifacts.LANDMARKS_TABLE)
        tips_measured.append(hands["tip_measured"].astype(bool)[kept][:, [THUMB_TIP, INDEX_TIP]].all(axis=1))
        w_err.append(1e3 * np.abs(actions["width"][kept] - truth.gripper_width[kept]))
        raw_pose = np.where(raw["valid"].astype(bool)[:, None, None], raw["T_cam_gripper"], np.nan)[kept]
        jitter_raw_p.append(position_jitter(raw_pose[:, :3, 3]))
        jitter_f_p.append(position_jitter(pose[:, :3, 3]))
        jitter_raw_r.append(angular_jitter(raw_pose[:, :3, :3]))
        jitter_f_r.append(angular_jitter(pose[:, :3, :3]))
        jitter_true_p.append(position_jitter(true_pose[:, :3, 3]))
        jitter_true_r.append(angular_jitter(true_pose[:, :3, :3]))
        lags.append(lag_frames(pose[:, :3, 3], true_pose[:, :3, 3]))
        error_jitter["raw_p"].append(position_jitter(raw_pose[:, :3, 3] - true_pose[:, :3, 3]))
        error_jitter["f_p"].append(position_jitter(pose[:, :3, 3] - true_pose[:, :3, 3]))
        error_jitter["raw_r"].append(angular_jitter(rotation_error_path(raw_pose[:, :3, :3], true_pose[:, :3, :3])))
        error_jitter["f_r"].append(angular_jitter(rotation_error_path(pose[:, :3, :3], true_pose[:, :3, :3])))
    figures: dict[str, Any] = {"episodes": len(t_err), "frames": int(sum(len(e) for e in t_err))}
    figures.update(percentile_figures("translation_mm", np.concatenate(t_err)))
    figures.update(percentile_figures("rotation_deg", np.concatenate(r_err)))
    seen, rotation = np.concatenate(tips_seen), np.concatenate(r_err)
    for name, part in (("tips_seen", seen), ("tip_hidden", ~seen)):
        split = percentile_figures("r", rotation[part])
        figures[f"rotation_deg_median_{name}"], figures[f"rotation_deg_p90_{name}"] = split["r_median"], split["r_p90"]
    measured = np.concatenate(tips_measured)
    figures["tip_hidden_fraction"] = float(np.mean(~seen)) if seen.size else float("nan")
    figures["tip_unmeasured_fraction"] = float(np.mean(~measured)) if measured.size else float("nan")
    figures["tip_visibility_agreement"] = float(np.mean(measured == seen)) if seen.size else float("nan")
    figures.update(percentile_figures("width_mm", np.concatenate(w_err)))
    raw_p, filt_p = float(np.nanmean(jitter_raw_p)), float(np.nanmean(jitter_f_p))
    raw_r, filt_r = float(np.nanmean(jitter_raw_r)), float(np.nanmean(jitter_f_r))
    figures.update({
        "jitter_position_raw": raw_p, "jitter_position_filtered": filt_p,
        "jitter_angular_raw": raw_r, "jitter_angular_filtered": filt_r,
        "jitter_reduction": min(raw_p / filt_p, raw_r / filt_r),
        "jitter_reduction_position": raw_p / filt_p, "jitter_reduction_angular": raw_r / filt_r,
        "jitter_position_truth": float(np.nanmean(jitter_true_p)), "jitter_angular_truth": float(np.nanmean(jitter_true_r)),
        "jitter_error_reduction_position": float(np.nanmean(error_jitter["raw_p"]) / np.nanmean(error_jitter["f_p"])),
        "jitter_error_reduction_angular": float(np.nanmean(error_jitter["raw_r"]) / np.nanmean(error_jitter["f_r"])),
        "lag_frames": int(np.max(np.abs(lags))) if lags else 0,
        "lag_frames_per_episode": lags,
    })
    return figures


def bench_retarget(
    episodes: int = 4, frames: int = 36, depth_noise: bool = True, seed: int = 0, fps: float = 10.0,
    include_example: Path | None = None, workdir: Path | None = None,
) -> dict[str, Any]:
    """Render `episodes` varied sequences (noise on by default), run up to actions, score them."""
    return run_benchmark(["actions"], evaluate_retarget, episodes, frames, depth_noise, seed, fps, include_example, workdir)
