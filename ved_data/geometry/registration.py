"""Register a depth image into another camera (colour): lift, move, project, keep the nearest.

Cameras whose depth sensor sits beside the colour sensor (Azure Kinect, raw ROS depth topics)
record depth in the depth camera's own frame. Every valid depth pixel is lifted to 3-D with the
depth camera's lens model (distortion included, `deproject_depth`), moved by the depth → colour
extrinsics, projected with the colour camera's lens model (`project_points`) and written to the
colour pixels it lands on; where several land on one pixel the nearest wins (z-buffer), so a
foreground edge occludes the background behind it as the colour camera sees it.

Each depth sample fills the 2×2 colour pixels around where it lands: the colour image is
usually denser than the depth image (Azure Kinect 720p: ~1.2 colour pixels per depth pixel),
and single-pixel splats would leave a grid of holes. This widens foreground edges by at most
one colour pixel.
"""

from __future__ import annotations

import numpy as np

from ved_data.geometry.camera import CameraIntrinsics, deproject_depth, project_points

SPLAT_OFFSETS = ((0, 0), (1, 0), (0, 1), (1, 1))


def register_depth(
    depth: np.ndarray,
    depth_camera: CameraIntrinsics,
    color_camera: CameraIntrinsics,
    T_color_depth: np.ndarray,
    depth_scale: float,
    valid: np.ndarray | None = None,
) -> np.ndarray:
    """Depth (raw units) of the depth camera → depth (same units) seen from the colour camera.

    Args:
        depth: (H_d, W_d) uint16 raw depth along the depth camera's optical axis; 0 = no reading.
        depth_camera, color_camera: intrinsics with their lens distortion.
        T_color_depth: (4, 4) maps depth-camera points (metres) into the colour camera's frame.
        depth_scale: metres per raw unit.
        valid: optional (H_d, W_d) bool, pixels whose lens model holds (e.g. inside a metric radius).

    Returns:
        (H_c, W_c) uint16 depth along the colour camera's optical axis, 0 where nothing landed.
    """
    z = depth.astype(np.float32) * np.float32(depth_scale)
    keep = depth > 0 if valid is None else (depth > 0) & valid
    points = deproject_depth(z, depth_camera)[keep]
    moved = points @ T_color_depth[:3, :3].T + T_color_depth[:3, 3]
    uv, z_color = project_points(moved, color_camera)
    ok = np.isfinite(uv).all(axis=1) & (z_color > 0)
    uv, z_color = uv[ok], z_color[ok]
    base_u = np.floor(uv[:, 0]).astype(np.int64)  # the 2×2 pixel centres (integers) around the landing point
    base_v = np.floor(uv[:, 1]).astype(np.int64)
    height, width = color_camera.height, color_camera.width
    pixels, depths = [], []
    for du, dv in SPLAT_OFFSETS:
        u, v = base_u + du, base_v + dv
        inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
        pixels.append(v[inside] * width + u[inside])
        depths.append(z_color[inside])
    pixel = np.concatenate(pixels)
    value = np.concatenate(depths)
    order = np.lexsort((value, pixel))  # by pixel, nearest first
    pixel, value = pixel[order], value[order]
    first = np.ones(pixel.size, dtype=bool)
    first[1:] = pixel[1:] != pixel[:-1]
    out = np.zeros(height * width, dtype=np.uint16)
    raw = np.rint(value[first] / depth_scale)
    out[pixel[first]] = np.clip(raw, 1, np.iinfo(np.uint16).max).astype(np.uint16)
    return out.reshape(height, width)
