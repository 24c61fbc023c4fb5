"""A per-frame colour model of the person's own skin (or glove, or sleeve), learned from the hand.

Why: depth alone cannot tell a fingertip from the object it presses on — both are one
depth-continuous surface — so a mask grown over depth and bounded near the finger bones takes
the object's face with it (59-76 % of a held foam block on a real D400 sequence). The skin
beside the bones, whatever its tone or lighting, is sampled every frame from pixels that lie
on the hand beyond doubt (close to the palm and finger bones), and a pixel near the grasp is
kept in the mask only if its chroma fits that sample. Chroma (Cr, Cb of YCrCb) is used because
it is far less sensitive to shading than RGB; brightness (Y) joins it with a wide spread, because
chroma alone did not separate a dark grey bottle from pale skin on a real ZED frame (2.6 sample
standard deviations apart) while brightness did (Y 66 against 138). Saturated pixels carry no
chroma and are treated as compatible with skin (overexposed skin against a white wall is
common), so the model never removes them on colour grounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ved_data.errors import VedError

#: Luma at or above which a pixel counts as saturated (no usable chroma).
SATURATED_LUMA = 235
#: Fewest sample pixels for a usable model.
MIN_SAMPLES = 50


@dataclass(frozen=True)
class SkinModel:
    """Mean and inverse covariance of (Y, Cr, Cb) over sample pixels known to be on the hand."""

    mean: np.ndarray
    """``(3,)`` mean YCrCb."""
    inverse_covariance: np.ndarray
    """``(3, 3)``."""
    num_samples: int

    def distance_sq(self, ycrcb: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distance of ``(..., 3)`` YCrCb pixels to the model, ``(...)``."""
        delta = ycrcb.astype(np.float32) - self.mean.astype(np.float32)
        return np.einsum("...i,...i->...", delta @ self.inverse_covariance.astype(np.float32), delta)


def to_ycrcb(rgb: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB -> YCrCb (OpenCV's conversion)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise VedError(f"to_ycrcb: expected (H, W, 3) uint8 RGB, got {rgb.dtype} {rgb.shape}")
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb)


def fit_skin_model(ycrcb_samples: np.ndarray, min_std: tuple[float, float, float] = (12.0, 3.0, 3.0)
                   ) -> SkinModel | None:
    """Robust (median / MAD-trimmed) YCrCb model from ``(N, 3)`` samples; None if too few.

    Saturated samples are left out (they carry no chroma); the covariance is floored at
    ``min_std`` per channel so that a very uniform hand does not make every other pixel an
    outlier (brightness gets the widest floor: shading changes it most).
    """
    samples = np.asarray(ycrcb_samples).reshape(-1, 3)
    samples = samples[samples[:, 0] < SATURATED_LUMA].astype(np.float64)
    if samples.shape[0] < MIN_SAMPLES:
        return None
    median = np.median(samples, axis=0)
    mad = np.median(np.abs(samples - median), axis=0) * 1.4826 + 1e-6
    core = np.all(np.abs(samples - median) <= 3.0 * mad, axis=1)
    if core.sum() < MIN_SAMPLES:
        core = np.ones(samples.shape[0], dtype=bool)
    mean = samples[core].mean(axis=0)
    covariance = np.cov(samples[core].T) + np.diag(np.square(min_std))
    return SkinModel(mean=mean, inverse_covariance=np.linalg.inv(covariance), num_samples=int(core.sum()))


def skin_compatible(ycrcb: np.ndarray, model: SkinModel | None, max_distance: float = 3.0) -> np.ndarray:
    """``(...)`` bool: within ``max_distance`` (Mahalanobis) of the model, or saturated.

    With no model every pixel is compatible (colour then plays no part)."""
    if model is None:
        return np.ones(ycrcb.shape[:-1], dtype=bool)
    return (model.distance_sq(ycrcb) <= max_distance ** 2) | (ycrcb[..., 0] >= SATURATED_LUMA)
