"""Re-rendering the canonical RGB view for a moved CER (augmentation and cue-conflict composites).

Why: an image policy reads `observation.images.<cam>`, the canonical view with the CER drawn in
black. When the CER moves, the view must move with it. Exactly that is only possible from a
CER-free background view of the same frame (`render_cer_view`), which the export writes with
`canonicalize --with-background`. Without it, `replace_cer_in_view` approximates one: the pixels the old CER covered (its
projected footprint, slightly grown) are filled from a CER-free median over the episode's views
(`episode_cer_free_background`), then the new CER is drawn. That is a composite, so copy-paste
artefacts are possible where the scene changed between frames (e.g. a moved object behind the old
CER). The dataset has no depth, so the drawn CER is never hidden by the scene.
"""

from __future__ import annotations

import cv2
import numpy as np

from ved_data.canonical_view import draw_points, episode_background, fill_embodiment
from ved_data.geometry.camera import CameraIntrinsics

# Pixels added around the old CER's footprint before filling it (anti-aliasing, rounding).
FOOTPRINT_GROW_PX = 2
FOOTPRINT_VALUE = (255, 255, 255)


def render_cer_view(background: np.ndarray, cer_cam: np.ndarray, intrinsics: CameraIntrinsics, voxel_size: float) -> np.ndarray:
    """(H, W, 3) uint8: the CER `cer_cam` (K, 3) drawn onto a CER-free `background` (H, W, 3) uint8."""
    if background.ndim != 3 or background.shape[2] != 3:
        raise ValueError(f"background must be (H, W, 3), got {background.shape}")
    no_depth = np.zeros(background.shape[:2], dtype=np.float32)
    return draw_points(background, no_depth, np.asarray(cer_cam, dtype=np.float64), intrinsics, voxel_size)


def cer_footprint(cer_cam: np.ndarray, intrinsics: CameraIntrinsics, voxel_size: float, grow_px: int = FOOTPRINT_GROW_PX) -> np.ndarray:
    """(H, W) bool: the pixels a CER `cer_cam` (K, 3) covers when drawn without occlusion, grown by `grow_px`."""
    blank = np.zeros((intrinsics.height, intrinsics.width, 3), dtype=np.uint8)
    drawn = draw_points(blank, np.zeros(blank.shape[:2], np.float32), np.asarray(cer_cam, np.float64), intrinsics, voxel_size, rgb=FOOTPRINT_VALUE)
    mask = drawn[..., 0] > 0
    if grow_px > 0:
        kernel = np.ones((2 * grow_px + 1, 2 * grow_px + 1), np.uint8)
        mask = cv2.dilate(mask.astype(np.uint8), kernel) > 0
    return mask


def episode_cer_free_background(views: np.ndarray, footprints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel median of an episode's views `(T, H, W, 3)` over frames whose CER `footprints (T, H, W)` miss it.

    Returns background (H, W, 3) uint8 and seen (H, W) bool (False where every frame had the CER).
    """
    return episode_background(views, footprints)


def replace_cer_in_view(
    view: np.ndarray,
    old_footprint: np.ndarray,
    new_cer_cam: np.ndarray,
    background: np.ndarray,
    seen: np.ndarray,
    intrinsics: CameraIntrinsics,
    voxel_size: float,
) -> np.ndarray:
    """(H, W, 3) uint8: `view` with the old CER's pixels filled from `background` and the new CER drawn."""
    if view.shape != background.shape or old_footprint.shape != view.shape[:2]:
        raise ValueError(f"view {view.shape}, background {background.shape} and footprint {old_footprint.shape} disagree")
    cleaned = fill_embodiment(view, old_footprint, background, seen)
    return render_cer_view(cleaned, new_cer_cam, intrinsics, voxel_size)


def chw_float_to_hwc_uint8(image) -> np.ndarray:
    """LeRobot's decoded frame (3, H, W) float in [0, 1] (tensor or array) as (H, W, 3) uint8."""
    array = image.detach().cpu().numpy() if hasattr(image, "detach") else np.asarray(image)
    if array.ndim != 3 or array.shape[0] != 3:
        raise ValueError(f"expected a (3, H, W) image, got {array.shape}")
    return (np.clip(array, 0.0, 1.0) * 255.0).round().astype(np.uint8).transpose(1, 2, 0)


def hwc_uint8_to_chw_float(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 as LeRobot's (3, H, W) float32 in [0, 1]."""
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got {image.shape}")
    return np.ascontiguousarray(image.transpose(2, 0, 1), dtype=np.float32) / np.float32(255.0)
