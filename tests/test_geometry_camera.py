"""Camera model: shapes, deprojection ↔ projection round trips, distortion, errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from conftest import TEST_DATA
from ved_data.errors import VedError
from ved_data.geometry.camera import (
    CameraIntrinsics,
    deproject_depth,
    pixel_grid,
    project_points,
    ray_grid,
)

AZURE_CALIBRATION = TEST_DATA / "azure_kinect_mug" / "calibration.json"


def azure_colour_camera_at_vga() -> CameraIntrinsics:
    """The Azure Kinect colour camera's real factory calibration (rational model), at 640×480.

    k4a stores normalised (cx, cy, fx, fy, k1..k6, codx, cody, p2, p1, ...); OpenCV wants
    (k1, k2, p1, p2, k3, k4, k5, k6). The 4:3 sensor scales to 640×480 without cropping.
    """
    cameras = json.loads(AZURE_CALIBRATION.read_text())["CalibrationInformation"]["Cameras"]
    colour = next(c for c in cameras if c["Location"].endswith("PV0"))
    cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, _, _, p2, p1 = colour["Intrinsics"]["ModelParameters"]
    return CameraIntrinsics(
        width=640,
        height=480,
        fx=fx * 640,
        fy=fy * 480,
        cx=cx * 640 - 0.5,
        cy=cy * 480 - 0.5,
        distortion=(k1, k2, p1, p2, k3, k4, k5, k6),
    )


@pytest.mark.parametrize("size", [(4, 3), (640, 480), (97, 61)])
def test_deproject_then_project_gives_the_pixel_grid_back(size: tuple[int, int]) -> None:
    width, height = size
    K = CameraIntrinsics(
        width, height, fx=0.9 * width, fy=0.85 * width, cx=width / 2 - 0.3, cy=height / 2 + 0.7
    )
    depth = np.random.default_rng(0).uniform(0.3, 3.0, (height, width)).astype(np.float32)
    points = deproject_depth(depth, K)
    assert points.shape == (height, width, 3)
    assert np.array_equal(points[..., 2], depth.astype(np.float64))
    uv, z = project_points(points.reshape(-1, 3), K)
    assert uv.shape == (width * height, 2) and z.shape == (width * height,)
    np.testing.assert_allclose(uv, pixel_grid(K).reshape(-1, 2), atol=1e-9)
    np.testing.assert_allclose(z, depth.reshape(-1), rtol=0, atol=1e-7)


def test_deprojection_matches_the_pinhole_formula_on_one_pixel() -> None:
    K = CameraIntrinsics(640, 480, fx=600.0, fy=500.0, cx=320.0, cy=240.0)
    depth = np.zeros((480, 640), np.float32)
    depth[340, 20] = 2.0  # row v = 340, column u = 20
    point = deproject_depth(depth, K)[340, 20]
    np.testing.assert_allclose(point, [(20 - 320) * 2.0 / 600, (340 - 240) * 2.0 / 500, 2.0])


def test_real_lens_distortion_round_trips_to_the_pixel_grid() -> None:
    K = azure_colour_camera_at_vga()
    depth = np.random.default_rng(1).uniform(0.4, 2.0, K.shape).astype(np.float32)
    points = deproject_depth(depth, K)
    uv, _ = project_points(points.reshape(-1, 3), K)
    assert np.abs(uv - pixel_grid(K).reshape(-1, 2)).max() < 1e-3
    # The distortion is real: ignoring it moves the corner rays by more than a pixel.
    pinhole = CameraIntrinsics(K.width, K.height, K.fx, K.fy, K.cx, K.cy)
    uv_pinhole, _ = project_points(points.reshape(-1, 3), pinhole)
    assert np.abs(uv_pinhole - pixel_grid(K).reshape(-1, 2)).max() > 1.0


def test_distorted_projection_agrees_with_opencv() -> None:
    K = azure_colour_camera_at_vga()
    points = np.random.default_rng(2).uniform([-0.3, -0.2, 0.5], [0.3, 0.2, 1.5], (50, 3))
    expected, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), K.matrix, np.asarray(K.distortion))
    uv, _ = project_points(points, K)
    np.testing.assert_allclose(uv, expected.reshape(-1, 2), atol=1e-9)


def test_ray_grid_is_cached_per_intrinsics_and_read_only() -> None:
    K = azure_colour_camera_at_vga()
    first = ray_grid(K)
    again = ray_grid(azure_colour_camera_at_vga())  # equal value, new object
    assert first[0] is again[0]
    with pytest.raises(ValueError):
        first[0][0, 0] = 1.0


def test_points_behind_the_camera_project_to_nan() -> None:
    K = CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    uv, z = project_points(np.array([[0.0, 0.0, 1.0], [0.1, 0.0, -1.0], [0.0, 0.0, 0.0]]), K)
    np.testing.assert_allclose(uv[0], [32.0, 24.0])
    assert np.isnan(uv[1:]).all()
    np.testing.assert_array_equal(z, [1.0, -1.0, 0.0])


def test_bad_inputs_raise_ved_errors() -> None:
    K = CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    with pytest.raises(VedError, match="depth must be"):
        deproject_depth(np.ones((48, 63), np.float32), K)
    with pytest.raises(VedError, match=r"\(N, 3\)"):
        project_points(np.ones((5, 2)), K)
    with pytest.raises(VedError, match="coefficients"):
        CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0, distortion=(0.1, 0.2, 0.0))
    with pytest.raises(VedError, match="focal"):
        CameraIntrinsics(64, 48, 0.0, 50.0, 32.0, 24.0)
    with pytest.raises(VedError, match="image size"):
        CameraIntrinsics(0, 48, 50.0, 50.0, 32.0, 24.0)


def test_distortion_given_as_a_list_is_stored_as_a_hashable_tuple() -> None:
    coefficients = [0.1, -0.05, 0.001, 0.0]
    K = CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0, distortion=coefficients)  # type: ignore[arg-type]
    assert K.distortion == (0.1, -0.05, 0.001, 0.0)
    same = CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0, distortion=tuple(coefficients))
    assert hash(K) == hash(same) and K == same
