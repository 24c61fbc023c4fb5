"""Pinhole camera model: intrinsics, depth deprojection and point projection.

Every stage that turns pixels into points (scene clouds, hand-landmark lifting) or points into
pixels (overlays, mask rendering) goes through this one module, so that the whole pipeline agrees
on the camera model. Frames follow docs/conventions.md: OpenCV camera frame (x right, y down,
z forward), metres.

Lens distortion uses OpenCV's model and coefficient order (k1, k2, p1, p2[, k3[, k4, k5, k6
[, s1..s4[, tx, ty]]]]). Undistorting every pixel of every frame would be wasteful, so the
undistorted normalised ray of each pixel is computed once per intrinsics (`cv2.undistortPointsIter`)
and cached; deprojecting a frame is then two multiplications per pixel.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass

import cv2
import numpy as np

from ved_data.errors import VedError

logger = logging.getLogger(__name__)

# OpenCV accepts these distortion-vector lengths (plain, +k3, rational, +thin prism, +tilt).
OPENCV_DISTORTION_LENGTHS = (4, 5, 8, 12, 14)
# Iterative undistortion settings: converge to well below 1e-3 px for real lenses.
UNDISTORT_MAX_ITERATIONS = 100
UNDISTORT_EPSILON = 1e-12
# Rays cached per intrinsics: a handful of cameras per run at most.
RAY_GRID_CACHE_SIZE = 8


class CameraModelError(VedError, ValueError):
    """Intrinsics or an array handed to the camera model have the wrong shape or values."""


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of one camera (depth registered to it), pixels.

    Frozen (hashable) so that per-camera precomputations can be cached by value.
    `distortion` is None for an ideal pinhole, else OpenCV's coefficient vector (k1, k2, p1, p2, ...).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise CameraModelError(f"image size must be positive, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise CameraModelError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if self.distortion is not None:
            if not isinstance(self.distortion, tuple):
                object.__setattr__(self, "distortion", tuple(float(c) for c in self.distortion))
            if len(self.distortion) not in OPENCV_DISTORTION_LENGTHS:
                raise CameraModelError(
                    f"distortion must have {OPENCV_DISTORTION_LENGTHS} coefficients (OpenCV order), "
                    f"got {len(self.distortion)}"
                )

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float64 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        """True when the distortion vector is given and not all zero."""
        return self.distortion is not None and any(c != 0.0 for c in self.distortion)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of images taken with this camera."""
        return (self.height, self.width)


def pixel_grid(intrinsics: CameraIntrinsics) -> np.ndarray:
    """(H, W, 2) float64 pixel coordinates (u, v) of every pixel centre, u = column, v = row."""
    u, v = np.meshgrid(
        np.arange(intrinsics.width, dtype=np.float64), np.arange(intrinsics.height, dtype=np.float64)
    )
    return np.stack([u, v], axis=-1)


@functools.lru_cache(maxsize=RAY_GRID_CACHE_SIZE)
def ray_grid(intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Normalised ray (x/z, y/z) of every pixel, (H, W) float64 each, read-only, cached per camera.

    With distortion the rays are undistorted once here (iteratively, to ~1e-12), so that
    deprojection never calls OpenCV per frame.
    """
    uv = pixel_grid(intrinsics)
    if intrinsics.has_distortion:
        stop = cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS
        criteria = (stop, UNDISTORT_MAX_ITERATIONS, UNDISTORT_EPSILON)
        rays = cv2.undistortPointsIter(
            uv.reshape(-1, 1, 2),
            intrinsics.matrix,
            np.asarray(intrinsics.distortion, dtype=np.float64),
            None,
            None,
            criteria,
        ).reshape(intrinsics.height, intrinsics.width, 2)
        ray_x = np.ascontiguousarray(rays[..., 0], dtype=np.float64)
        ray_y = np.ascontiguousarray(rays[..., 1], dtype=np.float64)
    else:
        ray_x = (uv[..., 0] - intrinsics.cx) / intrinsics.fx
        ray_y = (uv[..., 1] - intrinsics.cy) / intrinsics.fy
    ray_x.setflags(write=False)
    ray_y.setflags(write=False)
    logger.debug("built ray grid for %s", intrinsics)
    return ray_x, ray_y


@functools.lru_cache(maxsize=RAY_GRID_CACHE_SIZE)
def centered_pixel_offsets(intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(H*W,) float64 u - cx and v - cy of every pixel in row-major order, read-only, cached.

    Lets the RGB-D path gather offsets for its kept pixels instead of recomputing pixel indices.
    """
    uv = pixel_grid(intrinsics).reshape(-1, 2)
    u_offset = uv[:, 0] - intrinsics.cx
    v_offset = uv[:, 1] - intrinsics.cy
    u_offset.setflags(write=False)
    v_offset.setflags(write=False)
    return u_offset, v_offset


def check_depth_shape(depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> None:
    """Raise `CameraModelError` unless `depth_m` is an (H, W) image of this camera."""
    if depth_m.ndim != 2 or depth_m.shape != intrinsics.shape:
        raise CameraModelError(
            f"depth must be (H, W) = {intrinsics.shape} for this camera, got shape {depth_m.shape}"
        )


def deproject_depth(depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Lift a depth image to camera-frame points, one per pixel.

    Args:
        depth_m: (H, W) depth in metres along the optical axis (z); 0 or NaN marks no reading.
        intrinsics: the camera the depth is registered to.

    Returns:
        (H, W, 3) float64 points (x, y, z) in the camera frame; pixels without a reading keep
        z = depth (0 or NaN), so callers filter on z.

    Example:
        >>> K = CameraIntrinsics(4, 3, 2.0, 2.0, 1.5, 1.0)
        >>> deproject_depth(np.ones((3, 4), np.float32), K)[1, 3]
        array([0.75, 0.  , 1.  ])
    """
    check_depth_shape(depth_m, intrinsics)
    z = depth_m.astype(np.float64, copy=False)
    if intrinsics.has_distortion:
        ray_x, ray_y = ray_grid(intrinsics)
        x = ray_x * z
        y = ray_y * z
    else:
        # Same arithmetic as Open3D's CreatePointCloudFromRGBDImage: (u - cx) * z / fx.
        u = np.arange(intrinsics.width, dtype=np.float64)[None, :]
        v = np.arange(intrinsics.height, dtype=np.float64)[:, None]
        x = (u - intrinsics.cx) * z / intrinsics.fx
        y = (v - intrinsics.cy) * z / intrinsics.fy
    return np.stack([x, y, z], axis=-1)


def project_points(points: np.ndarray, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points to pixel coordinates (applying lens distortion if any).

    Args:
        points: (N, 3) camera-frame points, metres.
        intrinsics: the camera.

    Returns:
        uv: (N, 2) float64 pixel coordinates (u = column, v = row); NaN for points with z <= 0
            (behind the camera, no valid projection).
        z: (N,) float64 depth of each point.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise CameraModelError(f"points must be (N, 3), got shape {points.shape}")
    points = points.astype(np.float64, copy=False)
    z = points[:, 2].copy()
    in_front = z > 0
    uv = np.full((points.shape[0], 2), np.nan)
    if not in_front.any():
        return uv, z
    front = points[in_front]
    if intrinsics.has_distortion:
        projected, _ = cv2.projectPoints(
            front.reshape(-1, 1, 3),
            np.zeros(3),
            np.zeros(3),
            intrinsics.matrix,
            np.asarray(intrinsics.distortion, dtype=np.float64),
        )
        uv[in_front] = projected.reshape(-1, 2)
    else:
        uv[in_front, 0] = intrinsics.fx * front[:, 0] / front[:, 2] + intrinsics.cx
        uv[in_front, 1] = intrinsics.fy * front[:, 1] / front[:, 2] + intrinsics.cy
    return uv, z
