"""The robot rendered into the camera: its mask for removal (fast, OpenCV) and its depth (Open3D ray casting).

Mask. The robot's collision geometry is made of convex parts, and a convex part's silhouette is the
convex hull of its projected vertices, so filling each part's projected hull (OpenCV's
`fillConvexPoly`) is an exact render of the mask, at a small share of ray casting's cost per frame
(deployment renders every frame). The mask is then dilated by the recipe's square kernel, as hand
masks are, to cover calibration and joint-reading error. Where the scene's measured depth is known,
a dilated pixel is removed only if its depth lies within `depth_margin_m` of the depth range of the
part that covers it: the dilation is for image-plane error, and a table seen just beside the arm,
half a metre behind it, is scene.

Depth. `raycast_depth` casts one ray per pixel at a posed mesh (Open3D's `RaycastingScene`): the
robot's depth image, for the canonical depth view and as ground truth when a robot is rendered
into a real frame.
"""

from __future__ import annotations

import logging
from typing import Sequence

import cv2
import numpy as np

from ved_data.geometry.camera import CameraIntrinsics, project_points, ray_grid

logger = logging.getLogger(__name__)

# Parts nearer than this to the camera plane cannot be projected; they are left out of the mask.
NEAR_PLANE_M = 0.05


def _transform(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def posed_parts(part_vertices: Sequence[np.ndarray], part_poses: Sequence[np.ndarray], T_cam_base: np.ndarray) -> list[np.ndarray]:
    """Each part's hull vertices in the camera frame: T_cam_base · T_base_part · v."""
    return [_transform(v, T_cam_base @ T) for v, T in zip(part_vertices, part_poses)]


def _fill_part(canvas_mask: np.ndarray, near: np.ndarray, far: np.ndarray, uv: np.ndarray, z: np.ndarray) -> None:
    """Fill one part's projected hull into the mask and its depth range into near/far (in its bounding box)."""
    height, width = canvas_mask.shape
    lo = np.floor(uv.min(axis=0)).astype(int)
    hi = np.ceil(uv.max(axis=0)).astype(int) + 1
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], width), min(hi[1], height)
    if x0 >= x1 or y0 >= y1:
        return  # outside the image
    hull = cv2.convexHull(np.round(uv - (x0, y0)).astype(np.int32))
    box = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
    cv2.fillConvexPoly(box, hull, 1)
    inside = box.astype(bool)
    canvas_mask[y0:y1, x0:x1] |= inside
    region_near, region_far = near[y0:y1, x0:x1], far[y0:y1, x0:x1]
    region_near[inside] = np.minimum(region_near[inside], np.float32(z.min()))
    region_far[inside] = np.maximum(region_far[inside], np.float32(z.max()))


def render_mask(
    parts_cam: Sequence[np.ndarray],
    intrinsics: CameraIntrinsics,
    dilation_px: int,
    depth_m: np.ndarray | None = None,
    depth_margin_m: float | None = None,
) -> np.ndarray:
    """(H, W) bool: the pixels to remove for the robot whose convex parts are `parts_cam` (camera frame).

    Only the robot's bounding box (grown by the dilation) is rasterized and filtered: a robot
    covers a part of the frame, and the per-pixel work scales with that part.

    Args:
        parts_cam: per part, (V, 3) hull vertices in the camera frame.
        dilation_px: side of the square dilation kernel (0 = none).
        depth_m: the frame's measured depth (0 = none); with `depth_margin_m`, a dilated pixel is
            removed only where its depth is inside the covering part's range ± the margin, or unknown.
    """
    height, width = intrinsics.shape
    full = np.zeros((height, width), dtype=bool)
    projected = []
    for vertices in parts_cam:
        if vertices[:, 2].min() < NEAR_PLANE_M:
            logger.debug("a robot part crosses the camera's near plane; left out of the mask")
            continue
        uv, z = project_points(vertices, intrinsics)
        projected.append((uv, z))
    if not projected:
        return full
    grow = dilation_px // 2 + 1
    all_uv = np.concatenate([uv for uv, _ in projected])
    x0, y0 = (max(int(np.floor(c)) - grow, 0) for c in all_uv.min(axis=0))
    x1 = min(int(np.ceil(all_uv[:, 0].max())) + grow + 1, width)
    y1 = min(int(np.ceil(all_uv[:, 1].max())) + grow + 1, height)
    if x0 >= x1 or y0 >= y1:
        return full  # the robot is outside the image
    shape = (y1 - y0, x1 - x0)
    gate = depth_m is not None and depth_margin_m is not None
    mask = np.zeros(shape, dtype=bool)
    near = np.full(shape, np.inf, dtype=np.float32)
    far = np.zeros(shape, dtype=np.float32)
    for uv, z in projected:
        _fill_part(mask, near, far, uv - (x0, y0), z)
    kernel = np.ones((dilation_px, dilation_px), dtype=np.uint8) if dilation_px > 1 else None
    if kernel is not None:
        mask = cv2.dilate(mask.view(np.uint8), kernel).view(bool)
    if gate:
        if kernel is not None:
            far = cv2.dilate(far, kernel)
            near = cv2.erode(near, kernel)
        depth = np.asarray(depth_m, dtype=np.float32)[y0:y1, x0:x1]
        margin = np.float32(depth_margin_m)
        mask &= ~(depth > 0) | ((depth >= near - margin) & (depth <= far + margin))
    full[y0:y1, x0:x1] = mask
    return full


def raycast_depth(vertices_cam: np.ndarray, faces: np.ndarray, intrinsics: CameraIntrinsics, threads: int = 0) -> np.ndarray:
    """(H, W) float32 depth (z, metres) of a camera-frame triangle mesh at every pixel, 0 where it is missed."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices_cam, dtype=np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)))
    ray_x, ray_y = ray_grid(intrinsics)
    directions = np.stack([ray_x, ray_y, np.ones_like(ray_x)], axis=-1).reshape(-1, 3)
    rays = np.concatenate([np.zeros_like(directions), directions], axis=1).astype(np.float32)
    t_hit = scene.cast_rays(o3d.core.Tensor(rays), nthreads=threads)["t_hit"].numpy()
    depth = np.where(np.isfinite(t_hit), t_hit, 0.0).astype(np.float32)  # direction z = 1, so t = z
    return depth.reshape(intrinsics.shape)
