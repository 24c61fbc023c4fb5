"""RealSense-D415-like depth artefacts on a clean rendered depth map.

Why: the pipeline's hand lifting, masking and point-cloud stages meet real sensor depth, and a
benchmark on perfect depth would flatter them. The D415 traits modelled here, each cheap and
vectorized:

- axial noise growing with z² (stereo: σ_z = z² · σ_subpixel / (f · B)), partly spatially
  correlated as block matching makes it,
- the invalid band left of foreground edges where the right imager cannot see the background
  (occlusion shadow of a left-referenced stereo pair),
- flying pixels: depth values between foreground and background along depth edges,
- dropouts: small holes, more on dark surfaces, and no reading nearer than the minimum range.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class D415NoiseModel:
    """Parameters of the artefacts; defaults are those of a D415 at 640×480."""

    baseline_m: float = 0.055
    subpixel_sigma: float = 0.08
    """Stereo matching error in pixels (RMS)."""
    correlated_fraction: float = 0.7
    """Share of the noise variance that is spatially smooth (a few pixels' correlation)."""
    correlation_px: float = 3.0
    min_range_m: float = 0.28
    max_range_m: float = 4.0
    edge_jump_m: float = 0.02
    """Neighbouring-pixel depth jump that counts as a depth edge."""
    flying_pixel_probability: float = 0.35
    hole_fraction: float = 0.004
    """Share of pixels lost to small random holes."""
    dark_luma: float = 0.08
    dark_dropout_probability: float = 0.3


def depth_sigma(depth_m: np.ndarray, fx: float, model: D415NoiseModel) -> np.ndarray:
    """Axial noise σ (m) of a stereo depth sensor at depth z: z² · σ_d / (f · B)."""
    return depth_m.astype(np.float64) ** 2 * model.subpixel_sigma / (fx * model.baseline_m)


def stereo_shadow(depth_m: np.ndarray, fx: float, baseline_m: float) -> np.ndarray:
    """(H, W) bool: pixels the right imager cannot see (left-referenced stereo occlusion).

    A pixel u with disparity d is hidden when some pixel u' > u in the same row lands at or
    left of it in the right image: min over u' > u of (u' − d') < u − d.
    """
    if depth_m.ndim != 2:
        raise ValueError(f"depth_m must be (H, W), got {depth_m.shape}")
    h, w = depth_m.shape
    valid = depth_m > 0
    disparity = np.where(valid, fx * baseline_m / np.where(valid, depth_m, 1.0), 0.0)
    x_right = np.arange(w)[None, :] - disparity
    x_right = np.where(valid, x_right, np.inf)
    suffix_min = np.minimum.accumulate(x_right[:, ::-1], axis=1)[:, ::-1]
    right_of = np.concatenate([suffix_min[:, 1:], np.full((h, 1), np.inf)], axis=1)
    return valid & (right_of < x_right - 0.5)


def apply_depth_noise(
    depth_m: np.ndarray,
    color: np.ndarray,
    fx: float,
    rng: np.random.Generator,
    model: D415NoiseModel | None = None,
) -> np.ndarray:
    """Noisy copy (H, W) float32 of a clean depth map (m, 0 = no reading); color (H, W, 3) uint8."""
    if depth_m.ndim != 2 or color.shape != depth_m.shape + (3,):
        raise ValueError(f"depth (H, W) and color (H, W, 3) expected, got {depth_m.shape}, {color.shape}")
    model = model or D415NoiseModel()
    h, w = depth_m.shape
    clean = depth_m.astype(np.float64)
    valid = clean > 0

    sigma = depth_sigma(clean, fx, model)
    smooth = cv2.GaussianBlur(rng.standard_normal((h, w)), (0, 0), model.correlation_px)
    smooth /= max(float(smooth.std()), 1e-12)
    white = rng.standard_normal((h, w))
    c = model.correlated_fraction
    noisy = clean + sigma * (np.sqrt(c) * smooth + np.sqrt(1.0 - c) * white)

    # Flying pixels: along depth edges, a value somewhere between the two sides.
    lo = cv2.erode(np.where(valid, clean, np.inf).astype(np.float32), np.ones((3, 3), np.uint8))
    hi = cv2.dilate(clean.astype(np.float32), np.ones((3, 3), np.uint8))
    edge = valid & ((hi - lo) > model.edge_jump_m) & np.isfinite(lo)
    fly = edge & (rng.random((h, w)) < model.flying_pixel_probability)
    mix = rng.random((h, w))
    noisy = np.where(fly, lo + mix * (hi - lo), noisy)

    holes = stereo_shadow(clean, fx, model.baseline_m)
    blob = cv2.GaussianBlur(rng.standard_normal((h, w)), (0, 0), 1.5)
    holes |= blob > np.quantile(blob, 1.0 - model.hole_fraction)
    luma = color.astype(np.float64).mean(axis=2) / 255.0
    holes |= (luma < model.dark_luma) & (rng.random((h, w)) < model.dark_dropout_probability)
    holes |= (noisy < model.min_range_m) | (noisy > model.max_range_m)
    return np.where(valid & ~holes, noisy, 0.0).astype(np.float32)
