"""Canonical end-effector representation (CER): the pseudo-gripper cloud that replaces the hand.

The paper (appendix "CER Construction") builds a canonical template C0(w) in the gripper's local
frame — two finger boxes translated to x = ±w/2 and a proximal bar spanning the full gripper
range, sampled densely and voxel-downsampled at the cloud's 5 mm — and places it at the gripper
pose: C(T, w) = T · C0(w). Here every design is a pure function of (T_cam_gripper, width, design,
geometry, voxel size). Frame (docs/conventions.md): x = opening axis, y = z × x, z = approach axis
(palm → grasp point), origin at the grasp point; finger tips lie at z = 0.

Designs (the paper's CER ablation, Tab. "CER design"):
- ``gripper``  both fingers + proximal bar (the paper's design);
- ``tips``     only the distal `tip_length` (2 cm) of each finger, same cross-section;
- ``pose``     position + orientation: an axis triad of three line segments from the origin along
               +x, +y, +z, with different lengths so that the triad has no rotational symmetry;
- ``position`` one point at the grasp point.

Each module (finger, tip, bar) is voxelized in its own box frame, anchored at the box's min corner,
*before* it is translated into place, exactly as the paper describes ("... voxel-downsampled at
5 mm. Given w, the two finger modules are translated symmetrically to −w/2 and +w/2"). So the
point count K of a design does not depend on w, the finger separation is exactly w, and
C(T, w) = T · C0(w) holds to float rounding. At w < finger thickness the fingers interpenetrate
(at w = 0 their points coincide); K stays constant so batches keep a fixed size.

Templates are cached per (design, geometry, voxel size); `cer_points` only concatenates the cached
modules and applies T, a few microseconds per call, cheap enough for per-sample augmentation.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass

import numpy as np

from ved_data.errors import VedError
from ved_data.geometry.voxel import PAPER_VOXEL_SIZE_M, voxel_downsample_xyz

logger = logging.getLogger(__name__)

CER_DESIGNS: tuple[str, ...] = ("gripper", "tips", "pose", "position")
DEFAULT_CER_DESIGN = "gripper"
CER_RGB = (0.0, 0.0, 0.0)  # the CER is drawn black in the policy's coloured cloud

# Paper geometry (appendix "CER Construction") and the Dahuan AG-95 gripper.
PAPER_FINGER_SIZE_M = (0.01, 0.02, 0.06)  # along opening x, lateral y, approach z
PAPER_BAR_THICKNESS_M = 0.01  # along z
PAPER_BAR_SIZE_Y_M = 0.02
DAHUAN_AG95_MAX_WIDTH_M = 0.095
# Our choices for the ablation designs the paper only names.
TIP_LENGTH_M = 0.02  # "tips": the distal 2 cm of each finger
POSE_AXIS_LENGTHS_M = (0.04, 0.02, 0.06)  # "pose": triad lengths along x, y, z (all different)
# Dense sampling step = voxel / this, before voxelization (the paper: "sampled densely").
DENSE_SAMPLES_PER_VOXEL = 4
TEMPLATE_CACHE_SIZE = 64
# Tolerance on T_cam_gripper being a rigid transform (rotation orthonormal, last row 0 0 0 1).
RIGID_TOLERANCE = 1e-4


class CerError(VedError, ValueError):
    """A CER request is malformed: unknown design, bad pose matrix, bad width or geometry."""


@dataclass(frozen=True)
class GripperGeometry:
    """Sizes of the canonical gripper, metres, in the gripper frame (x opening, z approach).

    Fingers are boxes `finger_size` = (x, y, z) centred at x = ±w/2, spanning z ∈ [−finger_z, 0].
    The proximal bar is `bar_thickness` along z and `bar_size_y` along y, sits right behind the
    fingers (centred at z = −(finger_z + bar_thickness/2) = −0.065 by default) and spans the full
    range along x, ±(max_width/2 + finger_x/2).
    """

    finger_size: tuple[float, float, float] = PAPER_FINGER_SIZE_M
    bar_thickness: float = PAPER_BAR_THICKNESS_M
    bar_size_y: float = PAPER_BAR_SIZE_Y_M
    max_width: float = DAHUAN_AG95_MAX_WIDTH_M
    tip_length: float = TIP_LENGTH_M
    pose_axis_lengths: tuple[float, float, float] = POSE_AXIS_LENGTHS_M

    def __post_init__(self) -> None:
        object.__setattr__(self, "finger_size", tuple(float(s) for s in self.finger_size))
        object.__setattr__(self, "pose_axis_lengths", tuple(float(s) for s in self.pose_axis_lengths))
        sizes = {
            "finger_size": self.finger_size,
            "bar_thickness": (self.bar_thickness,),
            "bar_size_y": (self.bar_size_y,),
            "max_width": (self.max_width,),
            "tip_length": (self.tip_length,),
            "pose_axis_lengths": self.pose_axis_lengths,
        }
        for name, values in sizes.items():
            if not all(np.isfinite(v) and v > 0 for v in values):
                raise CerError(f"GripperGeometry.{name} must be positive metres, got {values}")
        if len(self.finger_size) != 3 or len(self.pose_axis_lengths) != 3:
            raise CerError("GripperGeometry.finger_size and pose_axis_lengths need 3 values (x, y, z)")
        if self.tip_length > self.finger_size[2]:
            raise CerError(f"tip_length {self.tip_length} exceeds the finger length {self.finger_size[2]}")

    @property
    def bar_center_z(self) -> float:
        """z of the proximal bar's centre: right behind the fingers (−0.065 m by default)."""
        return -(self.finger_size[2] + self.bar_thickness / 2)

    @property
    def bar_half_span_x(self) -> float:
        """Half the bar's extent along x: the outer faces of fully opened fingers."""
        return self.max_width / 2 + self.finger_size[0] / 2


PAPER_GRIPPER = GripperGeometry()


def _dense_box_samples(lo: np.ndarray, hi: np.ndarray, voxel_size: float) -> np.ndarray:
    """(S, 3) cell-centred regular grid filling the box [lo, hi] at about voxel/4 spacing.

    Cell centres (never the faces) so that no sample sits on a voxel boundary.
    """
    axes = []
    for a, b in zip(lo, hi):
        count = max(1, int(np.ceil((b - a) / (voxel_size / DENSE_SAMPLES_PER_VOXEL) - 1e-9)))
        step = (b - a) / count
        axes.append(a + step * (np.arange(count) + 0.5))
    grid = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.reshape(-1) for g in grid], axis=1)


def _voxelized_box(
    lo: tuple[float, float, float], hi: tuple[float, float, float], voxel_size: float
) -> np.ndarray:
    """(K, 3) float64: a box sampled densely and voxelized on a grid anchored at its min corner."""
    lo_array, hi_array = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    return voxel_downsample_xyz(_dense_box_samples(lo_array, hi_array, voxel_size), voxel_size, lo_array)


def _axis_triad(lengths: tuple[float, float, float], voxel_size: float) -> np.ndarray:
    """(K, 3) float64: the origin plus three segments along +x, +y, +z sampled at ~voxel spacing."""
    segments = [np.zeros((1, 3))]
    for axis, length in enumerate(lengths):
        count = max(1, int(round(length / voxel_size)))
        points = np.zeros((count, 3))
        points[:, axis] = length * np.arange(1, count + 1) / count
        segments.append(points)
    return np.concatenate(segments, axis=0)


@functools.lru_cache(maxsize=TEMPLATE_CACHE_SIZE)
def _module_templates(
    design: str, geometry: GripperGeometry, voxel_size: float
) -> tuple[np.ndarray | None, np.ndarray]:
    """(finger module centred at x = 0 or None, fixed part) of a design, float64, read-only.

    The finger module is placed at x = ±w/2 per call; the fixed part does not move with w.
    """
    fx, fy, fz = geometry.finger_size
    if design == "gripper":
        finger = _voxelized_box((-fx / 2, -fy / 2, -fz), (fx / 2, fy / 2, 0.0), voxel_size)
        half_span, z0 = geometry.bar_half_span_x, geometry.bar_center_z
        half_y, half_t = geometry.bar_size_y / 2, geometry.bar_thickness / 2
        bar_lo, bar_hi = (-half_span, -half_y, z0 - half_t), (half_span, half_y, z0 + half_t)
        fixed = _voxelized_box(bar_lo, bar_hi, voxel_size)
    elif design == "tips":
        finger = _voxelized_box((-fx / 2, -fy / 2, -geometry.tip_length), (fx / 2, fy / 2, 0.0), voxel_size)
        fixed = np.zeros((0, 3))
    elif design == "pose":
        finger, fixed = None, _axis_triad(geometry.pose_axis_lengths, voxel_size)
    elif design == "position":
        finger, fixed = None, np.zeros((1, 3))
    else:  # guarded by _check_design; kept so that a new name without a template fails loudly
        raise CerError(f"no template for CER design {design!r}")
    for array in (finger, fixed):
        if array is not None:
            array.setflags(write=False)
    logger.debug("built CER template %s (voxel %.4f m)", design, voxel_size)
    return finger, fixed


def _check_design(design: str) -> None:
    if design not in CER_DESIGNS:
        raise CerError(f"unknown CER design {design!r}; valid designs: {', '.join(CER_DESIGNS)}")


def _check_voxel_size(voxel_size: float) -> float:
    if not (np.isfinite(voxel_size) and voxel_size > 0):
        raise CerError(f"voxel_size must be a positive number of metres, got {voxel_size}")
    return float(voxel_size)


def _clipped_width(width: float, geometry: GripperGeometry) -> float:
    """Width clamped to the gripper's range [0, max_width] (a hand can open wider than the gripper)."""
    if not np.isfinite(width):
        raise CerError(f"gripper width must be finite, got {width}")
    return min(max(float(width), 0.0), geometry.max_width)


def cer_template(
    width: float,
    design: str = DEFAULT_CER_DESIGN,
    geometry: GripperGeometry = PAPER_GRIPPER,
    voxel_size: float = PAPER_VOXEL_SIZE_M,
) -> np.ndarray:
    """The canonical template C0(w) in the gripper frame.

    Args:
        width: gripper opening, metres; clamped to [0, geometry.max_width]. Ignored by the
            ``pose`` and ``position`` designs.
        design: one of `CER_DESIGNS`.
        geometry: gripper sizes (paper defaults).
        voxel_size: the scene cloud's voxel size, metres (paper: 5 mm).

    Returns:
        (K, 3) float32 points in the gripper frame; K depends on design, geometry and voxel size
        only (gripper, paper defaults, 5 mm: 2 × 96 finger + 168 bar = 360 points).

    Example:
        >>> cer_template(0.08).shape
        (360, 3)
    """
    return _template64(width, design, geometry, voxel_size).astype(np.float32)


def _template64(width: float, design: str, geometry: GripperGeometry, voxel_size: float) -> np.ndarray:
    _check_design(design)
    finger, fixed = _module_templates(design, geometry, _check_voxel_size(voxel_size))
    if finger is None:
        return fixed
    half = _clipped_width(width, geometry) / 2
    offset = np.array([half, 0.0, 0.0])
    return np.concatenate([finger - offset, finger + offset, fixed], axis=0)


def _check_rigid(T_cam_gripper: np.ndarray) -> np.ndarray:
    """Return T as float64 (4, 4) after checking that it is a finite rigid transform."""
    T = np.asarray(T_cam_gripper, dtype=np.float64)
    if T.shape != (4, 4):
        raise CerError(f"T_cam_gripper must be (4, 4), got shape {T.shape}")
    if not np.isfinite(T).all():
        raise CerError("T_cam_gripper contains NaN or inf")
    R = T[:3, :3]
    orthonormal_error = np.abs(R.T @ R - np.eye(3)).max()
    bottom_error = np.abs(T[3] - (0.0, 0.0, 0.0, 1.0)).max()
    if orthonormal_error > RIGID_TOLERANCE or bottom_error > RIGID_TOLERANCE or np.linalg.det(R) <= 0:
        raise CerError(
            "T_cam_gripper must be a rigid transform (orthonormal R with det +1, last row 0 0 0 1); "
            f"got |R^T R - I| = {orthonormal_error:.2e}, last row {T[3].tolist()}"
        )
    return T


def cer_points(
    T_cam_gripper: np.ndarray,
    width: float,
    design: str = DEFAULT_CER_DESIGN,
    geometry: GripperGeometry = PAPER_GRIPPER,
    voxel_size: float = PAPER_VOXEL_SIZE_M,
) -> np.ndarray:
    """The CER in the camera frame: C(T, w) = T · C0(w).

    Args:
        T_cam_gripper: (4, 4) gripper pose in the camera frame (maps gripper points to camera).
        width: gripper opening, metres, clamped to [0, geometry.max_width].
        design, geometry, voxel_size: as in `cer_template`.

    Returns:
        (K, 3) float32 camera-frame points (colour them `CER_RGB`), same row order as the template.
    """
    T = _check_rigid(T_cam_gripper)
    template = _template64(width, design, geometry, voxel_size)
    return (template @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
