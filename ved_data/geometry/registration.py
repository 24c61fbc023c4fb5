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
    uv, z_color = project_with_distortion(moved, color_camera)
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
    nearest = np.full(height * width, np.inf)
    np.minimum.at(nearest, np.concatenate(pixels), np.concatenate(depths))  # the z-buffer
    hit = np.isfinite(nearest)
    out = np.zeros(height * width, dtype=np.uint16)
    out[hit] = np.clip(np.rint(nearest[hit] / depth_scale), 1, np.iinfo(np.uint16).max).astype(np.uint16)
    return out.reshape(height, width)


#: OpenCV's distortion terms the vectorised projection below evaluates (k1, k2, p1, p2[, k3[, k4, k5, k6]]).
VECTORISED_DISTORTION_TERMS = 8


def project_with_distortion(points: np.ndarray, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """`project_points`, with OpenCV's rational lens model evaluated in NumPy for up to 8 coefficients.

    `cv2.projectPoints` also evaluates its derivatives and costs about 2 µs a point: 0.6 s for
    one Azure Kinect depth frame. The same polynomial (OpenCV's documented formula, checked
    against `cv2.projectPoints` in the tests) over arrays is ~10x faster. Longer coefficient
    vectors (thin prism, tilt) go to OpenCV.
    """
    coeffs = camera.distortion
    if coeffs is None or len(coeffs) > VECTORISED_DISTORTION_TERMS:
        return project_points(points, camera)
    k1, k2, p1, p2, k3, k4, k5, k6 = (tuple(coeffs) + (0.0,) * VECTORISED_DISTORTION_TERMS)[:VECTORISED_DISTORTION_TERMS]
    z = points[:, 2].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = points[:, 0] / z, points[:, 1] / z
    r2 = x * x + y * y
    r4, r6 = r2 * r2, r2 * r2 * r2
    radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    uv = np.stack([camera.fx * xd + camera.cx, camera.fy * yd + camera.cy], axis=1)
    uv[~(z > 0)] = np.nan
    return uv, z
