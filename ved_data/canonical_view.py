"""The canonical RGB view for 2-D policies: embodiment pixels filled in, the CER drawn in.

Image policies (ACT, diffusion) never see the point cloud, so they would still learn from the
human hand unless the image is canonicalized too. Masked pixels are filled with the episode's
background where another frame saw it (per-pixel median over the frames in which the pixel was not
masked and whose mask is trusted: the camera is static), else inpainted; then the CER's points are projected and drawn with
a z-buffer against the scene depth, so that the scene in front of the CER still hides it.
"""

from __future__ import annotations

import cv2
import numpy as np

from ved_data.geometry.camera import CameraIntrinsics, project_points

CER_RGB = (0, 0, 0)
INPAINT_RADIUS_PX = 5


def masked_median(
    frames: np.ndarray, masks: np.ndarray, trusted: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel median over the frames in which the pixel is a trusted, unmasked sample.

    A frame contributes a pixel only where its mask is False *and* the frame's mask is trusted as a
    whole (`trusted[t]`): an untrusted mask may have missed part of the hand, so none of that frame's
    pixels can be vouched for as background. Where no frame offers a sample, `seen` is False and
    the caller inpaints (see `fill_embodiment`).

    Same values as `np.nanmedian` over the samples (mean of the two middle values for an even
    count), computed by one sort per pixel of a sentinel-padded stack instead: `np.nanmedian`
    over a (T, H, W, 3) stack was the canonical stage's largest cost.

    Args:
        frames: (T, H, W) or (T, H, W, C) values (colour or depth).
        masks: (T, H, W) bool, True on the embodiment.
        trusted: (T,) bool, which frames' masks may be trusted (default: all).

    Returns:
        median (H, W[, C]) float32 (0 where never seen), and seen (H, W) bool.
    """
    if frames.shape[:3] != masks.shape:
        raise ValueError(f"frames (T,H,W[,C]) and masks (T,H,W) must agree, got {frames.shape} and {masks.shape}")
    count = len(frames)
    trusted = np.ones(count, dtype=bool) if trusted is None else np.asarray(trusted, dtype=bool)
    if trusted.shape != (count,):
        raise ValueError(f"trusted must be ({count},) bool, got shape {trusted.shape}")
    usable = ~masks & trusted[:, None, None]  # (T, H, W)
    image_shape = frames.shape[1:]
    channels = int(np.prod(image_shape[2:], dtype=np.int64))
    # (pixels*channels, T) with unusable samples at +inf, so that sorting puts the samples first.
    stack = frames.reshape(count, -1, channels).astype(np.float32)
    stack[~usable.reshape(count, -1)] = np.inf
    stack = np.ascontiguousarray(stack.transpose(1, 2, 0)).reshape(-1, count)
    stack.sort(axis=1)
    samples = np.repeat(usable.reshape(count, -1).sum(axis=0), channels)
    low = np.take_along_axis(stack, np.maximum(samples - 1, 0)[:, None] // 2, axis=1)[:, 0]
    high = np.take_along_axis(stack, (samples // 2)[:, None], axis=1)[:, 0]
    median = np.where(samples > 0, (low + high) / np.float32(2), np.float32(0)).astype(np.float32)
    seen = usable.any(axis=0)
    return median.reshape(image_shape), seen


def episode_background(
    colors: np.ndarray, masks: np.ndarray, trusted: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 background colour and (H, W) seen mask from (T, H, W, 3) colours and masks
    (only trusted, unmasked samples count; see `masked_median`)."""
    median, seen = masked_median(colors, masks, trusted)
    return median.round().clip(0, 255).astype(np.uint8), seen


def fill_embodiment(color: np.ndarray, mask: np.ndarray, background: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8: `color` with masked pixels taken from `background`, inpainting what no frame saw."""
    out = color.copy()
    out[mask] = background[mask]  # boolean rows: a fraction of np.copyto(where=mask[..., None])'s cost
    unseen = mask & ~seen
    if unseen.any():
        out = cv2.inpaint(out, unseen.astype(np.uint8), INPAINT_RADIUS_PX, cv2.INPAINT_TELEA)
    return out


def splat_points(
    depth_m: np.ndarray,
    points_cam: np.ndarray,
    intrinsics: CameraIntrinsics,
    point_size_m: float,
    occluding: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Where camera-frame points show in the image, with a z-buffer against the scene depth.

    Each point covers a square of its metric size (`point_size_m`, the voxel) at its depth. A pixel
    shows a point where the point is nearer than the scene, or the scene has no depth there, or the
    scene pixel may not occlude (`occluding` False, e.g. the removed embodiment).

    Args:
        depth_m: (H, W) float32 scene depth, 0 = none.
        points_cam: (K, 3) points, camera frame.
        occluding: (H, W) bool, which scene pixels may hide the points (default: all with depth).

    Returns:
        visible (H, W) bool, and zbuffer (H, W) float64: the nearest point's depth (inf where none).
    """
    if points_cam.ndim != 2 or points_cam.shape[1] != 3:
        raise ValueError(f"points_cam must be (K, 3), got {points_cam.shape}")
    height, width = depth_m.shape
    zbuffer = np.full((height, width), np.inf, dtype=np.float64)
    points = points_cam[points_cam[:, 2] > 1e-3]
    if len(points) == 0:
        return np.zeros((height, width), dtype=bool), zbuffer
    uv, z = project_points(points, intrinsics)
    half = np.maximum(1, np.ceil(0.5 * point_size_m * intrinsics.fx / z)).astype(int)
    offsets = np.arange(-int(half.max()), int(half.max()) + 1)
    du, dv = (grid.reshape(-1) for grid in np.meshgrid(offsets, offsets))
    u = np.round(uv[:, 0])[:, None].astype(int) + du[None]
    v = np.round(uv[:, 1])[:, None].astype(int) + dv[None]
    within = (np.abs(du)[None] <= half[:, None]) & (np.abs(dv)[None] <= half[:, None])
    within &= (u >= 0) & (u < width) & (v >= 0) & (v < height)
    zz = np.broadcast_to(z[:, None], u.shape)
    np.minimum.at(zbuffer, (v[within], u[within]), zz[within])
    visible = np.zeros((height, width), dtype=bool)
    if not within.any():
        return visible, zbuffer
    # the z-test only where points landed (their bounding box), not over the whole frame
    rows = slice(int(v[within].min()), int(v[within].max()) + 1)
    cols = slice(int(u[within].min()), int(u[within].max()) + 1)
    scene = depth_m[rows, cols].astype(np.float64)
    box = zbuffer[rows, cols]
    blocks = scene > 0 if occluding is None else (scene > 0) & occluding[rows, cols]
    visible[rows, cols] = np.isfinite(box) & (~blocks | (box < scene))
    return visible, zbuffer


def draw_points(
    image: np.ndarray,
    depth_m: np.ndarray,
    points_cam: np.ndarray,
    intrinsics: CameraIntrinsics,
    point_size_m: float,
    rgb: tuple[int, int, int] = CER_RGB,
    occluding: np.ndarray | None = None,
) -> np.ndarray:
    """(H, W, 3) uint8: `image` (not modified) with the points painted where `splat_points` shows them."""
    visible, _ = splat_points(depth_m, points_cam, intrinsics, point_size_m, occluding)
    out = image.copy()
    out[visible] = rgb
    return out


def canonical_depth(
    depth_m: np.ndarray,
    mask: np.ndarray | None,
    background_depth: np.ndarray | None,
    points_cam: np.ndarray | None,
    intrinsics: CameraIntrinsics,
    point_size_m: float,
) -> np.ndarray:
    """(H, W) float32 canonical depth: embodiment pixels from the background depth (0 where never
    seen), then the CER's depth drawn in where it is visible."""
    out = depth_m.astype(np.float32).copy()
    if mask is not None:
        out[mask] = background_depth[mask] if background_depth is not None else 0.0
    if points_cam is not None and len(points_cam):
        visible, zbuffer = splat_points(out, points_cam, intrinsics, point_size_m)
        out[visible] = zbuffer[visible]
    return out
