"""Bridge small depth holes so that region growing can cross them.

Why: real sensors leave invalid pixels exactly where the embodiment mask needs continuity — a
RealSense or ToF camera loses the forearm's silhouette and the wrist crease (mixed or saturated
returns), a stereo camera (ZED) loses low-texture skin. A flood fill over depth stops at a hole,
so a forearm behind a band of invalid pixels is not depth-connected to the hand and stays in the
cloud. Giving each hole pixel the depth of its nearest valid pixel (within ``max_gap_px``) lets the
fill cross the band; the bridged pixels are reported so that callers never deproject them into
the point cloud (they carry no measurement).
"""

from __future__ import annotations

import cv2
import numpy as np

from ved_data.errors import VedError


def bridge_depth_holes(depth_m: np.ndarray, max_gap_px: int, min_depth_m: float = 0.0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Fill invalid depth pixels with the depth of the nearest valid pixel, up to ``max_gap_px`` away.

    Args:
        depth_m: ``(H, W)`` float depth in metres; values ``<= min_depth_m`` or non-finite are holes.
        max_gap_px: largest distance (pixels, L2) from a valid pixel that a hole pixel is bridged;
            0 disables bridging.
        min_depth_m: depths at or below this count as holes.

    Returns:
        ``(filled, bridged)``: ``(H, W)`` float32 depth with bridged holes filled, and the
        ``(H, W)`` bool map of the pixels that were filled.
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    if depth.ndim != 2:
        raise VedError(f"bridge_depth_holes: depth must be (H, W), got {depth.shape}")
    holes = ~np.isfinite(depth) | (depth <= min_depth_m)
    if max_gap_px <= 0 or not holes.any() or holes.all():
        return np.where(holes, 0.0, depth).astype(np.float32), np.zeros(depth.shape, dtype=bool)
    # Distance of every pixel to its nearest valid pixel, with that pixel's label (one C pass).
    distance, labels = cv2.distanceTransformWithLabels(holes.astype(np.uint8), cv2.DIST_L2, 5,
                                                       labelType=cv2.DIST_LABEL_PIXEL)
    # DIST_LABEL_PIXEL numbers the zero (valid) pixels 1..n in row-major order (boolean indexing's order).
    nearest_depth = np.concatenate([[0.0], depth[~holes]]).astype(np.float32)
    bridged = holes & (distance <= max_gap_px)
    filled = np.where(holes, 0.0, depth).astype(np.float32)
    filled[bridged] = nearest_depth[labels[bridged]]
    return filled, bridged
