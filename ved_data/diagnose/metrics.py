"""The cue-conflict quantities of the paper (§"Cue-Conflict Diagnostic", appendix "Action Distance").

    d(a1, a2) = ‖p1 − p2‖ + λ_R · geodesic(R1, R2)          (gripper width excluded)
    G_E = d(s, a_j) − d(â, a_j)     progress toward the embodiment-implied action
    G_T = d(s, a_i) − d(â, a_i)     progress toward the task-implied action
    ΔG = G_E − G_T,   EFR = mean(ΔG > 0)

Actions are absolute 10-vectors `[x, y, z, r00, r10, r20, r01, r11, r21, width]` (or the 9 leading
values); rotations come back from the 6-D part by Gram-Schmidt, as everywhere in ved-data.
"""

from __future__ import annotations

import numpy as np

from ved_data.geometry.rotations import geodesic_angle, rotation_from_6d

# Paper: λ_R = 0.06 m/rad, "the approximate gripper length".
PAPER_LAMBDA_R_M_PER_RAD = 0.06


def _check_actions(a: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim < 1 or a.shape[-1] not in (9, 10):
        raise ValueError(f"{name}: expected actions (*, 10) or (*, 9), got shape {a.shape}")
    return a


def action_distance(a1: np.ndarray, a2: np.ndarray, lambda_r: float = PAPER_LAMBDA_R_M_PER_RAD) -> np.ndarray:
    """d(a1, a2) (*,) metres for actions (*, 10) or (*, 9) (broadcasting); the width is ignored."""
    a1, a2 = _check_actions(a1, "a1"), _check_actions(a2, "a2")
    translation = np.linalg.norm(a1[..., :3] - a2[..., :3], axis=-1)
    rotation = geodesic_angle(rotation_from_6d(a1[..., 3:9]), rotation_from_6d(a2[..., 3:9]))
    return translation + lambda_r * rotation


def progress_gains(
    s: np.ndarray, a_hat: np.ndarray, a_task: np.ndarray, a_embodiment: np.ndarray, lambda_r: float = PAPER_LAMBDA_R_M_PER_RAD
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(G_E, G_T, ΔG), each (*,), from the current state s, the prediction â, a_i (task) and a_j (embodiment)."""
    g_e = action_distance(s, a_embodiment, lambda_r) - action_distance(a_hat, a_embodiment, lambda_r)
    g_t = action_distance(s, a_task, lambda_r) - action_distance(a_hat, a_task, lambda_r)
    return g_e, g_t, g_e - g_t


def embodiment_following_rate(delta_g: np.ndarray) -> float:
    """EFR = fraction of ΔG (N,) strictly above 0 (NaN for N = 0)."""
    delta_g = np.asarray(delta_g, dtype=np.float64).reshape(-1)
    return float(np.mean(delta_g > 0)) if delta_g.size else float("nan")
