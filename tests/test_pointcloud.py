"""RGB-D → scene cloud: filtering, cropping, the fixed-origin voxel grid, and parity with Open3D.

Parity method. Open3D's `voxel_down_sample` anchors its grid at the cloud's own
`min_bound - voxel/2`; ours is anchored at the workspace's min corner. To compare on one grid,
`open3d_scene_cloud` appends one sentinel point at `workspace.min - voxel/2` after Open3D's crop:
every cropped point is >= workspace.min, so the sentinel is Open3D's min bound on all three axes
and its anchor becomes `workspace.min - voxel` — the same lattice as ours, shifted by exactly one
voxel. The sentinel is alone in its voxel (real points are at least half a voxel above it) and
that voxel is dropped. A second test checks the other way round without any sentinel: our grid
anchored where Open3D anchors its own (its cropped cloud's min bound - voxel/2).

Without distortion our deprojection uses Open3D's arithmetic ((u - cx) * z / fx in float64), so
`canonical_scene_cloud` (keys from float64 points) gives the *identical* voxel set. Going through
the public float32 `rgbd_to_points` first rounds x and y by up to ~1e-7 relative, which moves a
point lying that close to a voxel face into the neighbouring voxel. With calibrated intrinsics
(TUM's fr1 values) no point lies that close: 0 differing voxels measured, 0.1 % allowed. With
the round nominal intrinsics (fx = 525, cx = 319.5) and depth in 1/5000 m steps,
x = (u - cx) * z / fx lands within float32 rounding of a 5 mm face for many pixels (a number-
theoretic coincidence: 0.33 % of voxels measured at 5 mm, 0.41 % at 2 cm), so 0.5 % is allowed.
z is never rounded (it is the float32 depth itself).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest

from conftest import TEST_DATA
from ved_data.errors import VedError
from ved_data.geometry.camera import CameraIntrinsics, deproject_depth, project_points
from ved_data.geometry.pointcloud import (
    PAPER_WORKSPACE,
    WorkspaceBox,
    benchmark_canonical_vs_open3d,
    canonical_scene_cloud,
    open3d_scene_cloud,
    rgbd_to_points,
)
from ved_data.geometry.voxel import (
    PAPER_VOXEL_SIZE_M,
    PAPER_WORKSPACE_MAX_M,
    PAPER_WORKSPACE_MIN_M,
    voxel_average_columns,
    voxel_downsample,
    voxel_downsample_xyz,
    voxel_keys,
)

TUM_DIR = TEST_DATA / "rgbd_tum_desk"
TUM_DEPTH_SCALE = 5000.0  # TUM RGB-D: depth value / 5000 = metres
TUM_INTRINSICS = CameraIntrinsics(640, 480, fx=525.0, fy=525.0, cx=319.5, cy=239.5)
# The desk lies 1.4-3.2 m from the camera, beyond the paper's crop; this box holds most of it.
TUM_WORKSPACE = WorkspaceBox(min=(-1.0, -0.8, 1.4), max=(1.2, 0.9, 3.0))
COLOUR_TOLERANCE = 1.0 / 255.0
POSITION_TOLERANCE_M = 1e-6
# TUM RGB-D "freiburg1" Kinect calibration (non-round values, unlike the nominal 525 / 319.5).
TUM_FR1_INTRINSICS = CameraIntrinsics(640, 480, fx=517.306, fy=516.469, cx=318.643, cy=255.314)
# Fractions of voxels allowed to differ on the float32 path, see the module docstring.
FLOAT32_PATH_MAX_DIFFERING = 0.001
FLOAT32_PATH_MAX_DIFFERING_ROUND_INTRINSICS = 0.005


@pytest.fixture(scope="module")
def tum_frame() -> tuple[np.ndarray, np.ndarray]:
    """The real Kinect desk frame: (480, 640, 3) uint8 RGB and (480, 640) float32 metres."""
    color, raw = tum_raw_frame()
    return color, raw.astype(np.float32) / np.float32(TUM_DEPTH_SCALE)


def tum_raw_frame() -> tuple[np.ndarray, np.ndarray]:
    """(480, 640, 3) uint8 RGB and the (480, 640) uint16 depth as stored (value / 5000 = m)."""
    color = cv2.cvtColor(cv2.imread(str(TUM_DIR / "TUM_color.png"), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    raw = cv2.imread(str(TUM_DIR / "TUM_depth.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    return color, raw


def synthetic_tabletop(
    K: CameraIntrinsics,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A table plane seen from above at an angle, a box on it, a 'hand' blob, holes and NaNs.

    Depth is quantised to millimetres like a real sensor, so many points fall exactly on the
    5 mm voxel faces of the paper grid in decimal terms: a hard case for grid agreement.
    Returns colour (H, W, 3) uint8, depth (H, W) float32 metres, hand mask (H, W) bool.
    """
    rng = np.random.default_rng(7)
    v, u = np.mgrid[0 : K.height, 0 : K.width].astype(np.float64)
    ray_y = (v - K.cy) / K.fy
    # Plane y = 0.35 - 0.55 (z - 0.6): z = (0.35 + 0.33) / (ray_y + 0.55).
    depth = (0.35 + 0.55 * 0.6) / (ray_y + 0.55)
    box = (u > 250) & (u < 380) & (v > 200) & (v < 300)
    depth[box] -= 0.12
    depth = np.round(depth * 1000) / 1000
    depth[rng.random(depth.shape) < 0.03] = 0.0  # dropouts
    depth[:5, :] = np.nan
    depth[depth > 2.0] = 0.0
    hand = (u - 500) ** 2 + (v - 380) ** 2 < 60**2
    color = np.stack([u % 256, v % 256, (u + v) % 256], axis=-1).astype(np.uint8)
    color[box] = (200, 30, 40)
    return color, depth.astype(np.float32), hand


def assert_same_voxels(ours, theirs, max_differing: float = 0.0) -> None:
    """Same occupied voxels (up to a `max_differing` fraction), same mean colour in each.

    Voxels are matched by their mean positions (nearest neighbour, within 1e-6 m, one to one)
    rather than by re-deriving keys from the means: a float32 mean of points lying exactly on a
    voxel face can round to the other side of it. Equal means to 1e-6 m mean equal members.
    """
    xyz_ours, rgb_ours = (np.asarray(a, dtype=np.float64) for a in ours)
    xyz_theirs, rgb_theirs = (np.asarray(a, dtype=np.float64) for a in theirs)
    search = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(xyz_ours))
    search.knn_index()
    nearest, squared = search.knn_search(o3d.core.Tensor(xyz_theirs), 1)
    nearest, distance = nearest.numpy().ravel(), np.sqrt(squared.numpy().ravel())
    matched = distance <= POSITION_TOLERANCE_M
    assert len(np.unique(nearest[matched])) == matched.sum(), "two Open3D voxels matched one of ours"
    differing = (len(xyz_ours) - matched.sum()) + (len(xyz_theirs) - matched.sum())
    assert differing <= max_differing * len(xyz_theirs), f"{differing} of {len(xyz_theirs)} voxels differ"
    colour_error = np.abs(rgb_ours[nearest[matched]] - rgb_theirs[matched]).max()
    assert colour_error <= COLOUR_TOLERANCE, f"colours differ by {colour_error * 255:.2f} / 255"


# --- rgbd_to_points ---------------------------------------------------------------------------


def test_rgbd_to_points_drops_holes_mask_and_crops_to_the_box() -> None:
    K = CameraIntrinsics(640, 480, fx=500.0, fy=500.0, cx=319.5, cy=239.5)
    depth = np.full(K.shape, 1.0, np.float32)
    depth[100:110, :] = 0.0  # no reading
    depth[200, :] = np.nan
    mask = np.zeros(K.shape, bool)
    mask[300:320, 50:60] = True
    color = np.zeros((*K.shape, 3), np.uint8)
    color[..., 0] = 255
    color[..., 1] = np.arange(K.width) % 256
    # At z = 1, x = (u - 319.5) / 500 <= 0.2 keeps u <= 419; y >= -0.3 keeps v >= 89.5.
    workspace = WorkspaceBox(min=(-1.0, -0.3, 0.5), max=(0.2, 1.0, 1.5))
    xyz, rgb = rgbd_to_points(color, depth, K, mask, workspace)
    kept_rows = [v for v in range(90, 480) if not (100 <= v < 110 or v == 200)]
    expected = len(kept_rows) * 420 - 20 * 10
    assert xyz.shape == (expected, 3) and rgb.shape == (expected, 3)
    assert xyz.dtype == np.float32 and rgb.dtype == np.float32
    assert np.all(xyz[:, 2] == 1.0)
    assert xyz[:, 0].max() <= 0.2 and xyz[:, 1].min() >= -0.3
    uv, _ = project_points(xyz, K)
    u = np.rint(uv[:, 0]).astype(int)
    np.testing.assert_allclose(rgb[:, 1], (u % 256) / 255.0, atol=1e-6)
    assert np.all(rgb[:, 0] == 1.0)


def test_rgbd_to_points_with_distortion_lifts_each_pixel_onto_its_own_ray() -> None:
    K = CameraIntrinsics(320, 240, 280.0, 280.0, 160.0, 120.0, distortion=(-0.12, 0.05, 0.001, -0.0005, 0.0))
    depth = np.random.default_rng(3).uniform(0.5, 1.2, K.shape).astype(np.float32)
    color = np.zeros((*K.shape, 3), np.uint8)
    xyz, _ = rgbd_to_points(color, depth, K, None, WorkspaceBox((-5, -5, 0.1), (5, 5, 5)))
    assert len(xyz) == K.width * K.height
    uv, _ = project_points(xyz.astype(np.float64), K)
    grid = np.stack(np.meshgrid(np.arange(K.width), np.arange(K.height)), -1).reshape(-1, 2)
    assert np.abs(uv - grid).max() < 1e-2  # float32 points: ~1e-7 relative


def test_rgbd_to_points_rejects_mismatched_shapes() -> None:
    K = CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    depth = np.ones(K.shape, np.float32)
    with pytest.raises(VedError, match="color"):
        rgbd_to_points(np.zeros((48, 64, 3), np.float32), depth, K)
    with pytest.raises(VedError, match="mask_remove"):
        rgbd_to_points(np.zeros((48, 64, 3), np.uint8), depth, K, np.zeros((48, 64), np.uint8))
    with pytest.raises(VedError, match="depth"):
        rgbd_to_points(np.zeros((48, 64, 3), np.uint8), depth[:, :10], K)


def test_paper_workspace_is_the_default() -> None:
    assert PAPER_WORKSPACE.min == PAPER_WORKSPACE_MIN_M == (-0.5, -0.6, 0.3)
    assert PAPER_WORKSPACE.max == PAPER_WORKSPACE_MAX_M == (0.5, 0.4, 1.3)
    assert WorkspaceBox() == PAPER_WORKSPACE
    with pytest.raises(VedError, match="below"):
        WorkspaceBox(min=(0, 0, 1), max=(1, 1, 1))


# --- voxel_downsample ---------------------------------------------------------------------------


def test_voxel_means_of_hand_made_points() -> None:
    xyz = np.array([[0.001, 0.001, 0.001], [0.003, 0.002, 0.004], [0.012, 0.0, 0.0], [-0.004, 0.0, 0.0]])
    rgb = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.2, 0.2, 0.2], [0.5, 0.5, 0.5]])
    out_xyz, out_rgb = voxel_downsample(xyz, rgb, 0.005, (0.0, 0.0, 0.0))
    # Voxels (-1,0,0), (0,0,0) and (2,0,0), in key order.
    np.testing.assert_allclose(out_xyz, [[-0.004, 0, 0], [0.002, 0.0015, 0.0025], [0.012, 0, 0]], atol=1e-8)
    np.testing.assert_allclose(out_rgb, [[0.5, 0.5, 0.5], [0.5, 0.5, 0.0], [0.2, 0.2, 0.2]], atol=1e-7)


def test_voxel_grid_is_anchored_at_the_fixed_origin_not_the_cloud_minimum() -> None:
    """A cloud and a part of it put shared points into the same voxels (frame-to-frame stability)."""
    rng = np.random.default_rng(4)
    full = rng.uniform([-0.2, -0.2, 0.5], [0.2, 0.2, 0.9], (5000, 3))
    part = full[full[:, 0] > 0.0123]  # its own minimum is off the 5 mm lattice
    origin = np.array(PAPER_WORKSPACE_MIN_M)
    full_xyz, _ = voxel_downsample(full, np.zeros_like(full), PAPER_VOXEL_SIZE_M, origin)
    part_xyz, _ = voxel_downsample(part, np.zeros_like(part), PAPER_VOXEL_SIZE_M, origin)
    full_keys = {tuple(k) for k in voxel_keys(full_xyz, PAPER_VOXEL_SIZE_M, origin)}
    part_keys = voxel_keys(part_xyz, PAPER_VOXEL_SIZE_M, origin)
    assert all(tuple(k) in full_keys for k in part_keys)
    # Every output point lies inside the 5 mm cell of the fixed lattice that its key names.
    cell_lo = origin + part_keys * PAPER_VOXEL_SIZE_M
    assert np.all(part_xyz >= cell_lo - 1e-7) and np.all(part_xyz < cell_lo + PAPER_VOXEL_SIZE_M + 1e-7)


def test_voxel_output_is_sorted_by_key_and_independent_of_input_order() -> None:
    rng = np.random.default_rng(5)
    xyz = rng.uniform(-0.1, 0.1, (3000, 3))
    rgb = rng.uniform(0, 1, (3000, 3))
    a_xyz, a_rgb = voxel_downsample(xyz, rgb, 0.01, (-0.1, -0.1, -0.1))
    perm = rng.permutation(3000)
    b_xyz, b_rgb = voxel_downsample(xyz[perm], rgb[perm], 0.01, (-0.1, -0.1, -0.1))
    np.testing.assert_allclose(a_xyz, b_xyz, atol=1e-7)
    np.testing.assert_allclose(a_rgb, b_rgb, atol=1e-6)
    keys = voxel_keys(a_xyz, 0.01, np.array([-0.1, -0.1, -0.1]))
    linear = (keys[:, 0] * 1000 + keys[:, 1]) * 1000 + keys[:, 2]
    assert np.all(np.diff(linear) > 0)
    np.testing.assert_allclose(voxel_downsample_xyz(xyz, 0.01, (-0.1, -0.1, -0.1)), a_xyz, atol=1e-7)


def test_points_exactly_on_a_face_fall_in_the_upper_voxel() -> None:
    """0.875 m (exact in binary) is the face 0.3 + 115 * 0.005; plain float64 gives 114.99999999999999."""
    keys = voxel_keys(np.array([[0.0, 0.0, 0.875], [0.0, 0.0, 0.8749]]), 0.005, np.array([0.0, 0.0, 0.3]))
    np.testing.assert_array_equal(keys[:, 2], [115, 114])


def test_voxel_downsample_edge_cases() -> None:
    empty_xyz, empty_rgb = voxel_downsample(np.zeros((0, 3)), np.zeros((0, 3)))
    assert empty_xyz.shape == (0, 3) and empty_rgb.shape == (0, 3)
    with pytest.raises(VedError, match="voxel_size"):
        voxel_downsample(np.zeros((2, 3)), np.zeros((2, 3)), 0.0)
    with pytest.raises(VedError, match="same length"):
        voxel_downsample(np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(VedError, match=r"\(N, 3\)"):
        voxel_downsample(np.zeros((2, 2)), np.zeros((2, 3)))


# --- parity with Open3D ---------------------------------------------------------------------


@pytest.mark.parametrize("voxel", [PAPER_VOXEL_SIZE_M, 0.02])
def test_real_frame_matches_open3d_exactly(tum_frame, voxel: float) -> None:
    color, depth = tum_frame
    ours = canonical_scene_cloud(color, depth, TUM_INTRINSICS, None, TUM_WORKSPACE, voxel)
    theirs = open3d_scene_cloud(color, depth, TUM_INTRINSICS, TUM_WORKSPACE, voxel)
    assert len(ours[0]) > 10_000 if voxel == PAPER_VOXEL_SIZE_M else len(ours[0]) > 2_000
    assert len(ours[0]) == len(theirs[0])
    assert_same_voxels(ours, theirs)


@pytest.mark.parametrize(
    ("intrinsics", "max_differing"),
    [
        (TUM_FR1_INTRINSICS, FLOAT32_PATH_MAX_DIFFERING),
        (TUM_INTRINSICS, FLOAT32_PATH_MAX_DIFFERING_ROUND_INTRINSICS),
    ],
)
def test_real_frame_float32_path_matches_open3d_within_boundary_rounding(
    tum_frame, intrinsics: CameraIntrinsics, max_differing: float
) -> None:
    color, depth = tum_frame
    xyz, rgb = rgbd_to_points(color, depth, intrinsics, None, TUM_WORKSPACE)
    ours = voxel_downsample(xyz, rgb, PAPER_VOXEL_SIZE_M, TUM_WORKSPACE.min_array)
    theirs = open3d_scene_cloud(color, depth, intrinsics, TUM_WORKSPACE, PAPER_VOXEL_SIZE_M)
    assert_same_voxels(ours, theirs, max_differing)


def test_open3d_own_anchor_is_reproduced_without_a_sentinel(tum_frame) -> None:
    """Plain Open3D path from the uint16 file; our grid anchored where Open3D anchors its own."""
    color, depth = tum_frame
    voxel = 0.01
    _, raw = tum_raw_frame()
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(color),
        o3d.geometry.Image(raw),
        depth_scale=TUM_DEPTH_SCALE,
        depth_trunc=10.0,
        convert_rgb_to_intensity=False,
    )
    pinhole = o3d.camera.PinholeCameraIntrinsic(640, 480, 525.0, 525.0, 319.5, 239.5)
    cloud = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, pinhole)
    cloud = cloud.crop(o3d.geometry.AxisAlignedBoundingBox(TUM_WORKSPACE.min_array, TUM_WORKSPACE.max_array))
    anchor = cloud.get_min_bound() - voxel * 0.5
    down = cloud.voxel_down_sample(voxel)
    theirs = (np.asarray(down.points), np.asarray(down.colors))
    points = deproject_depth(depth, TUM_INTRINSICS).reshape(-1, 3)
    kept = (points[:, 2] > 0) & TUM_WORKSPACE.contains(points)
    xyz, rgb = voxel_average_columns(
        *points[kept].T, tuple(color.reshape(-1, 3)[kept].T / 255.0), voxel, anchor
    )
    assert_same_voxels((xyz, rgb), theirs)


def test_synthetic_frame_with_hand_mask_matches_open3d() -> None:
    K = CameraIntrinsics(640, 480, fx=600.0, fy=600.0, cx=319.5, cy=239.5)
    color, depth, hand = synthetic_tabletop(K)
    ours = canonical_scene_cloud(color, depth, K, hand, PAPER_WORKSPACE, PAPER_VOXEL_SIZE_M)
    # Open3D has no mask argument: the same pixels are removed by zeroing their depth.
    theirs = open3d_scene_cloud(color, np.where(hand, 0.0, depth).astype(np.float32), K)
    assert len(ours[0]) > 5_000
    assert_same_voxels(ours, theirs)
    # The masked hand left nothing behind: no output point projects into the (eroded) blob.
    uv, _ = project_points(ours[0].astype(np.float64), K)
    u, v = uv[:, 0], uv[:, 1]
    assert not np.any((u - 500) ** 2 + (v - 380) ** 2 < 50**2)


def test_benchmark_helper_reports_both_paths(tum_frame) -> None:
    color, depth = tum_frame
    figures = benchmark_canonical_vs_open3d(color, depth, TUM_INTRINSICS, TUM_WORKSPACE, 0.02, repeats=2)
    assert 0 < figures["ours_min_ms"] <= figures["ours_ms"] and 0 < figures["open3d_min_ms"] <= figures["open3d_ms"]
    assert figures["ratio_vs_open3d"] == pytest.approx(figures["open3d_min_ms"] / figures["ours_min_ms"])
    assert figures["voxels_ours"] > 0 and figures["points_in_workspace"] >= figures["voxels_ours"]


@pytest.mark.parametrize("frame", [0, 17])
def test_example_frame_matches_open3d_exactly(frame: int) -> None:
    """The bundled example (real pipeline input), in the paper's workspace at 5 mm."""
    from ved_data.capture import open_episode

    episode = open_episode(Path(__file__).resolve().parents[1] / "examples" / "raw" / "episode_001")
    color, depth = episode.read_color(frame), episode.read_depth_m(frame)
    ours = canonical_scene_cloud(color, depth, episode.intrinsics, None, PAPER_WORKSPACE, PAPER_VOXEL_SIZE_M)
    theirs = open3d_scene_cloud(color, depth, episode.intrinsics, PAPER_WORKSPACE, PAPER_VOXEL_SIZE_M)
    assert len(ours[0]) > 10_000
    assert_same_voxels(ours, theirs)


# --- the frame path's crop and keys -----------------------------------------------------------


def test_crop_depth_interval_is_exactly_the_box_test_on_the_coordinate() -> None:
    """The per-pixel depth interval holds exactly the float32 depths whose coordinate, computed as
    Open3D does ((u - cx) * z / fx in float64), lies in [low, high] — checked one ulp either side."""
    from ved_data.geometry.pointcloud import _depth_interval

    rng = np.random.default_rng(3)
    offset = np.concatenate([np.arange(-320, 320) + 0.5, [0.0], rng.normal(0, 200, 64)])
    low, high, focal = -1.0, 1.2, 525.0
    first, last = _depth_interval(offset, focal, low, high)
    probes = [first, last, np.nextafter(first, np.float32(0)), np.nextafter(last, np.float32(np.inf)),
              rng.uniform(0.01, 6, offset.shape).astype(np.float32)]
    for z in probes:
        z = np.where(np.isfinite(z) & (z > 0), z, np.float32(1.0)).astype(np.float32)
        x = offset * z.astype(np.float64) / focal
        np.testing.assert_array_equal((z >= first) & (z <= last), (x >= low) & (x <= high))


def test_points_exactly_on_the_box_faces_are_cropped_as_open3d_does() -> None:
    """Round intrinsics and depths exact in binary put pixels exactly on the box's faces: x = -1.0 m
    at u = 57 for z = 2 m, y = 0.9 m on row 397 for z = 3 m (also the box's far face). The frame
    path's crop (a depth interval per pixel) must keep exactly the points Open3D's crop keeps.
    Compared point by point: on such data voxel faces are hit too, where Open3D's floor and our
    face nudge legitimately differ."""
    from ved_data.geometry.pointcloud import frame_grid

    K = TUM_INTRINSICS
    depth_by_row = np.array([2.0, 1.5, 3.0, 2.5, 1.75], dtype=np.float32)[np.arange(K.height) % 5]
    depth = np.ascontiguousarray(np.broadcast_to(depth_by_row[:, None], K.shape))
    x = (np.arange(K.width) - K.cx)[None, :] * depth.astype(np.float64) / K.fx
    y = (np.arange(K.height) - K.cy)[:, None] * depth.astype(np.float64) / K.fy
    assert (x == -1.0).sum() > 50 and (y == 0.9).sum() > 500  # the case under test does occur
    box = WorkspaceBox(min=(-1.0, -0.8, 1.4), max=(1.2, 0.9, 3.0))
    grid = frame_grid(K, box, 0.01)
    kept = (depth >= grid.z_low) & (depth <= grid.z_high)
    ours = deproject_depth(depth, K)[kept]
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.zeros((*K.shape, 3), np.uint8)), o3d.geometry.Image(depth),
        depth_scale=1.0, depth_trunc=float(np.inf), convert_rgb_to_intensity=False)
    pinhole = o3d.camera.PinholeCameraIntrinsic(K.width, K.height, K.fx, K.fy, K.cx, K.cy)
    cloud = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, pinhole)
    theirs = np.asarray(cloud.crop(o3d.geometry.AxisAlignedBoundingBox(box.min_array, box.max_array)).points)
    assert len(ours) == len(theirs) > 100_000
    np.testing.assert_array_equal(np.unique(ours, axis=0), np.unique(theirs, axis=0))


def test_non_finite_depth_is_no_reading(tum_frame) -> None:
    color, depth = tum_frame
    broken = depth.copy()
    broken[::7, ::5] = np.nan
    broken[3::11, ::3] = np.inf
    ours = canonical_scene_cloud(color, broken, TUM_INTRINSICS, None, TUM_WORKSPACE, 0.02)
    theirs = open3d_scene_cloud(color, np.nan_to_num(broken, posinf=0.0), TUM_INTRINSICS, TUM_WORKSPACE, 0.02)
    assert len(ours[0]) == len(theirs[0])
    assert_same_voxels(ours, theirs)


def test_frame_path_with_distortion_voxelizes_the_undistorted_points(tum_frame) -> None:
    """With lens distortion every pixel has its own ray: the frame path must give the voxels of
    the float64 points ray * z cropped to the box (Open3D has no distortion to compare with)."""
    color, depth = tum_frame
    K = CameraIntrinsics(640, 480, 517.3, 516.5, 318.6, 255.3, distortion=(0.26, -0.95, -0.005, 0.002, 1.16))
    ours = canonical_scene_cloud(color, depth, K, None, TUM_WORKSPACE, PAPER_VOXEL_SIZE_M)
    points = deproject_depth(depth, K).reshape(-1, 3)
    kept = (points[:, 2] > 0) & TUM_WORKSPACE.contains(points)
    reference = voxel_average_columns(*points[kept].T, tuple(color.reshape(-1, 3)[kept].T / 255.0),
                                      PAPER_VOXEL_SIZE_M, TUM_WORKSPACE.min_array)
    assert len(ours[0]) == len(reference[0]) > 10_000
    assert_same_voxels(ours, reference)
