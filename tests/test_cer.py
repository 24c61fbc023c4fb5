"""CER designs: geometry against the paper's spec, C(T, w) = T · C0(w), designs and errors."""

from __future__ import annotations

import numpy as np
import pytest

from ved_data.cer import (
    CER_DESIGNS,
    GripperGeometry,
    cer_points,
    cer_template,
)
from ved_data.errors import VedError

VOXEL = 0.005
SPEC_TOLERANCE = VOXEL  # "within one voxel"


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by `angle` about unit `axis` (Rodrigues), written out for the test."""
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def pose(axis=(0.3, -0.5, 0.8), angle=1.1, translation=(0.12, -0.05, 0.74)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation_about(np.asarray(axis, float), angle)
    T[:3, 3] = translation
    return T


def to_gripper_frame(points_cam: np.ndarray, T_cam_gripper: np.ndarray) -> np.ndarray:
    T_gripper_cam = np.linalg.inv(T_cam_gripper)
    return points_cam.astype(np.float64) @ T_gripper_cam[:3, :3].T + T_gripper_cam[:3, 3]


def extent(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box of voxel centres grown by half a voxel: the volume the voxels cover."""
    return points.min(axis=0) - VOXEL / 2, points.max(axis=0) + VOXEL / 2


@pytest.mark.parametrize("width", [0.0, 0.037, 0.08, 0.095])
def test_gripper_cer_matches_the_paper_geometry(width: float) -> None:
    T = pose()
    local = to_gripper_frame(cer_points(T, width, "gripper", voxel_size=VOXEL), T)
    fingers = local[local[:, 2] > -0.06]
    bar = local[local[:, 2] < -0.06]
    left, right = fingers[fingers[:, 0] < 0], fingers[fingers[:, 0] > 0]
    if width == 0.0:  # both fingers on x = 0: split the coincident points in half instead
        left, right = fingers[: len(fingers) // 2], fingers[len(fingers) // 2 :]
    for finger, centre_x in ((left, -width / 2), (right, width / 2)):
        lo, hi = extent(finger)
        np.testing.assert_allclose((lo + hi)[0] / 2, centre_x, atol=SPEC_TOLERANCE)
        np.testing.assert_allclose(hi - lo, [0.01, 0.02, 0.06], atol=SPEC_TOLERANCE)
        np.testing.assert_allclose([lo[2], hi[2]], [-0.06, 0.0], atol=SPEC_TOLERANCE)
        np.testing.assert_allclose((lo + hi)[1] / 2, 0.0, atol=1e-6)  # float32 points
    lo, hi = extent(bar)
    half_span = 0.095 / 2 + 0.01 / 2
    np.testing.assert_allclose([lo[0], hi[0]], [-half_span, half_span], atol=SPEC_TOLERANCE)
    np.testing.assert_allclose(hi - lo, [2 * half_span, 0.02, 0.01], atol=SPEC_TOLERANCE)
    np.testing.assert_allclose((lo[2] + hi[2]) / 2, -0.065, atol=SPEC_TOLERANCE)
    # Point count: finger and bar volumes in 5 mm voxels.
    per_finger = round(0.01 / VOXEL) * round(0.02 / VOXEL) * round(0.06 / VOXEL)
    per_bar = round(2 * half_span / VOXEL) * round(0.02 / VOXEL) * round(0.01 / VOXEL)
    assert len(local) == 2 * per_finger + per_bar


def test_finger_separation_is_the_width_exactly() -> None:
    narrow, wide = cer_template(0.02), cer_template(0.09)
    assert narrow.shape == wide.shape  # K does not depend on w
    shift = wide - narrow
    moved = np.abs(shift[:, 0]) > 0
    np.testing.assert_allclose(np.abs(shift[moved, 0]), 0.035, atol=1e-7)  # (0.09 - 0.02) / 2
    assert moved.sum() == 2 * 96  # only the finger points moved; the bar stayed


def test_cer_is_the_template_moved_by_T_exactly() -> None:
    T = pose(axis=(-0.2, 0.9, 0.1), angle=-2.3, translation=(-0.31, 0.2, 1.05))
    for design in CER_DESIGNS:
        template = cer_template(0.06, design).astype(np.float64)
        expected = template @ T[:3, :3].T + T[:3, 3]
        np.testing.assert_allclose(cer_points(T, 0.06, design), expected, atol=1e-6)
        np.testing.assert_allclose(to_gripper_frame(cer_points(T, 0.06, design), T), template, atol=2e-6)


def test_identity_pose_gives_the_template() -> None:
    np.testing.assert_array_equal(cer_points(np.eye(4), 0.05), cer_template(0.05))


def test_width_is_clamped_to_the_gripper_range() -> None:
    np.testing.assert_array_equal(cer_template(0.2), cer_template(0.095))
    np.testing.assert_array_equal(cer_template(-0.01), cer_template(0.0))
    small = GripperGeometry(max_width=0.05)
    np.testing.assert_array_equal(cer_template(0.08, geometry=small), cer_template(0.05, geometry=small))


def test_tips_design_keeps_the_distal_part_of_the_fingers_only() -> None:
    tips = cer_template(0.08, "tips")
    lo, hi = extent(tips)
    np.testing.assert_allclose([lo[2], hi[2]], [-0.02, 0.0], atol=1e-9)
    finger_columns = np.sort(np.unique(np.round(tips[:, 0], 6)))
    np.testing.assert_allclose(finger_columns, [-0.0425, -0.0375, 0.0375, 0.0425])
    gripper = {tuple(p) for p in np.round(cer_template(0.08, "gripper"), 6)}
    assert all(tuple(p) in gripper for p in np.round(tips, 6))  # a subset of the full gripper


def test_pose_design_is_an_asymmetric_axis_triad() -> None:
    triad = cer_template(0.08, "pose").astype(np.float64)
    on_axis = [(np.count_nonzero(triad, axis=1) == 1) & (triad[:, a] > 0) for a in range(3)]
    lengths = [triad[mask, a].max() for a, mask in enumerate(on_axis)]
    np.testing.assert_allclose(lengths, [0.04, 0.02, 0.06])
    assert np.sum(np.all(triad == 0, axis=1)) == 1  # the origin, once
    assert sum(mask.sum() for mask in on_axis) + 1 == len(triad)
    # Width-independent, and it turns with the pose: the z arm ends at origin + 6 cm * R[:, 2].
    np.testing.assert_array_equal(triad, cer_template(0.0, "pose"))
    T = pose()
    z_arm_end = T[:3, 3] + 0.06 * T[:3, 2]
    assert np.min(np.linalg.norm(cer_points(T, 0.03, "pose") - z_arm_end, axis=1)) < 1e-6


def test_position_design_is_the_grasp_point() -> None:
    T = pose()
    np.testing.assert_allclose(cer_points(T, 0.05, "position"), T[None, :3, 3], atol=1e-6)


def test_voxel_size_changes_the_sampling_not_the_extent() -> None:
    coarse, fine = cer_template(0.08, voxel_size=0.01), cer_template(0.08, voxel_size=0.0025)
    assert len(fine) > 4 * len(coarse)
    for points, voxel in ((coarse, 0.01), (fine, 0.0025)):
        lo = points.min(axis=0) - voxel / 2
        hi = points.max(axis=0) + voxel / 2
        covered = [lo[0], hi[0], lo[2], hi[2]]
        np.testing.assert_allclose(covered, [-0.0525, 0.0525, -0.07, 0.0], atol=voxel / 2 + 1e-7)


def test_bad_requests_raise_ved_errors_naming_the_problem() -> None:
    with pytest.raises(VedError, match="gripper, tips, pose, position"):
        cer_template(0.05, "claw")
    with pytest.raises(VedError, match=r"\(4, 4\)"):
        cer_points(np.eye(3), 0.05)
    scaled = np.eye(4)
    scaled[:3, :3] *= 2.0
    with pytest.raises(VedError, match="rigid"):
        cer_points(scaled, 0.05)
    mirrored = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(VedError, match="rigid"):
        cer_points(mirrored, 0.05)
    with pytest.raises(VedError, match="finite"):
        cer_points(np.eye(4), float("nan"))
    with pytest.raises(VedError, match="positive"):
        GripperGeometry(finger_size=(0.01, 0.0, 0.06))
    with pytest.raises(VedError, match="voxel_size"):
        cer_template(0.05, voxel_size=0.0)


def test_template_cache_returns_independent_arrays() -> None:
    first = cer_template(0.05)
    first[:] = 0.0
    assert np.abs(cer_template(0.05)).max() > 0.04
