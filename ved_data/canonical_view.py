"""The canonical RGB view for 2-D policies: embodiment pixels filled in, the CER drawn in.

Image policies (ACT, diffusion) never see the point cloud, so they would still learn from the
human hand unless the image is canonicalized too. Masked pixels are filled with the episode's
background where another frame saw it (per-pixel median over the frames in which the pixel was not
masked: the camera is static), else inpainted; then the CER's points are projected and drawn with
a z-buffer against the scene depth, so that the scene in front of the CER still hides it.
"""

from __future__ import annotations

import cv2
import numpy as np

from ved_data.geometry.camera import CameraIntrinsics, project_points

CER_RGB = (0, 0, 0)
INPAINT_RADIUS_PX = 5


def episode_background(colors: np.ndarray, masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel median colour over the frames in which the pixel is not masked.

    Args:
        colors: (T, H, W, 3) uint8.
        masks: (T, H, W) bool, True on the embodiment.

    Returns:
        background (H, W, 3) uint8, and seen (H, W) bool: False where every frame was masked.
    """
    if colors.ndim != 4 or masks.shape != colors.shape[:3]:
        raise ValueError(f"colors (T,H,W,3) and masks (T,H,W) expected, got {colors.shape} and {masks.shape}")
    stack = colors.astype(np.float32)
    stack[masks] = np.nan
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            median = np.nanmedian(stack, axis=0)
    seen = ~np.all(masks, axis=0)
    background = np.nan_to_num(median, nan=0.0).round().clip(0, 255).astype(np.uint8)
    return background, seen


def fill_embodiment(color: np.ndarray, mask: np.ndarray, background: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8: `color` with masked pixels taken from `background`, inpainting what no frame saw."""
    out = color.copy()
    out[mask] = background[mask]
    unseen = mask & ~seen
    if unseen.any():
        out = cv2.inpaint(out, unseen.astype(np.uint8), INPAINT_RADIUS_PX, cv2.INPAINT_TELEA)
    return out


def draw_points(
    image: np.ndarray,
    depth_m: np.ndarray,
    points_cam: np.ndarray,
    intrinsics: CameraIntrinsics,
    point_size_m: float,
    rgb: tuple[int, int, int] = CER_RGB,
    occluding: np.ndarray | None = None,
) -> np.ndarray:
    """Splat camera-frame points into the image with a z-buffer against the scene depth.

    Each point is drawn as a square of its metric size (`point_size_m`, the voxel) at its depth.
    A pixel is painted only where the point is nearer than the scene (or the scene has no depth,
    or the scene pixel is `occluding`=False, e.g. the removed embodiment).

    Args:
        image: (H, W, 3) uint8 (not modified).
        depth_m: (H, W) float32 scene depth, 0 = none.
        points_cam: (K, 3) points, camera frame.
        occluding: (H, W) bool, which scene pixels may hide the points (default: all with depth).
    """
    if points_cam.ndim != 2 or points_cam.shape[1] != 3:
        raise ValueError(f"points_cam must be (K, 3), got {points_cam.shape}")
    out = image.copy()
    in_front = points_cam[:, 2] > 1e-3
    if not in_front.any():
        return out
    points = points_cam[in_front]
    uv, z = project_points(points, intrinsics)
    height, width = depth_m.shape
    half = np.maximum(1, np.ceil(0.5 * point_size_m * intrinsics.fx / z)).astype(int)
    radius = int(half.max())
    offsets = np.arange(-radius, radius + 1)
    du, dv = np.meshgrid(offsets, offsets)
    du, dv = du.reshape(-1), dv.reshape(-1)
    u = np.round(uv[:, 0])[:, None].astype(int) + du[None]
    v = np.round(uv[:, 1])[:, None].astype(int) + dv[None]
    within = (np.abs(du)[None] <= half[:, None]) & (np.abs(dv)[None] <= half[:, None])
    within &= (u >= 0) & (u < width) & (v >= 0) & (v < height)
    zz = np.broadcast_to(z[:, None], u.shape)
    u, v, zz = u[within], v[within], zz[within]
    zbuffer = np.full((height, width), np.inf, dtype=np.float64)
    np.minimum.at(zbuffer, (v, u), zz)
    scene = depth_m.astype(np.float64)
    blocks = scene > 0 if occluding is None else (scene > 0) & occluding
    visible = np.isfinite(zbuffer) & (~blocks | (zbuffer < scene))
    out[visible] = rgb
    return out
