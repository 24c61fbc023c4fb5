"""One frame canonicalized: P̃ = (P \\ P_emb) ∪ C(T, w), and the canonical RGB (and depth) view beside it.

Shared by the canonical stage (every frame of a recorded episode) and the live canonicalizer
(`ved_data.deploy`, one frame of a running robot), so that a deployed policy sees its observations
made by exactly the code that made its training data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ved_data.canonical_view import canonical_depth, draw_points, fill_embodiment
from ved_data.cer import GripperGeometry, cer_points
from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE
from ved_data.geometry.camera import CameraIntrinsics
from ved_data.geometry.pointcloud import canonical_scene_cloud
from ved_data.geometry.voxel import WorkspaceBox

VARIANTS = ("mask+cer", "mask", "cer", "vanilla")


@dataclass(frozen=True)
class FrameSettings:
    """What shapes a canonical frame: crop, voxel, CER design and geometry, and the variant's two switches."""

    workspace: WorkspaceBox
    voxel_size: float
    cer_design: str
    geometry: GripperGeometry
    remove_embodiment: bool
    add_cer: bool
    with_depth: bool = False

    @classmethod
    def for_variant(cls, variant: str, workspace: WorkspaceBox, voxel_size: float, cer_design: str,
                    geometry: GripperGeometry, with_depth: bool = False) -> "FrameSettings":
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; choose one of {', '.join(VARIANTS)}")
        return cls(workspace, voxel_size, cer_design, geometry,
                   remove_embodiment=variant in ("mask+cer", "mask"), add_cer=variant in ("mask+cer", "cer"),
                   with_depth=with_depth)


@dataclass(frozen=True)
class CanonicalFrame:
    """points (M, 6) float32 xyz + rgb (scene rows, then the CER's), labels (M,) uint8, the
    canonical view (H, W, 3) uint8 and, with `with_depth`, the canonical depth (H, W) float32 m.
    `cer_free_view` is the view before the CER is drawn (what `--with-background` exports, so that
    on-the-fly augmentation can draw a moved CER on it)."""

    points: np.ndarray
    labels: np.ndarray
    view: np.ndarray
    view_depth: np.ndarray | None
    scene_points: int
    cer_free_view: np.ndarray


def canonicalize_frame(
    color: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    embodiment_mask: np.ndarray | None,
    pose: np.ndarray | None,
    width: float | None,
    settings: FrameSettings,
    background: np.ndarray | None = None,
    seen: np.ndarray | None = None,
    background_depth: np.ndarray | None = None,
) -> CanonicalFrame:
    """The canonical cloud and views of one frame.

    Args:
        embodiment_mask: (H, W) bool, the (dilated) embodiment pixels; needed when the variant
            removes the embodiment. With `remove_embodiment`, masked pixels of the view are taken from
            `background` where `seen`, else inpainted (`background=None`: all inpainted).
        pose, width: the CER's pose in the camera (4, 4) and width (m); needed when the variant adds it.
        background_depth: the depth view's fill for masked pixels (with `with_depth`; None = 0).
    """
    mask = embodiment_mask if settings.remove_embodiment else None
    if settings.remove_embodiment and mask is None:
        raise ValueError("this variant removes the embodiment: an embodiment mask is needed")
    xyz, rgb = canonical_scene_cloud(color, depth_m, intrinsics, mask, settings.workspace, settings.voxel_size)
    if mask is not None:
        if background is None:
            background = np.zeros((*intrinsics.shape, 3), dtype=np.uint8)
            seen = np.zeros(intrinsics.shape, dtype=bool)
        view = fill_embodiment(color, mask, background, seen)
    else:
        view = color
    cer_free_view = view
    cer = None
    if settings.add_cer:
        if pose is None or width is None:
            raise ValueError("this variant adds the CER: its pose and width are needed")
        cer = cer_points(np.asarray(pose, dtype=np.float64), float(width), design=settings.cer_design,
                         geometry=settings.geometry, voxel_size=settings.voxel_size)
        occluding = ~mask if mask is not None else None
        view = draw_points(view, depth_m, cer, intrinsics, settings.voxel_size, occluding=occluding)
    view_depth = None
    if settings.with_depth:
        view_depth = canonical_depth(depth_m, mask, background_depth, cer, intrinsics, settings.voxel_size)
    return CanonicalFrame(*_cloud_with_cer(xyz, rgb, cer), view, view_depth, len(xyz), cer_free_view)


def _cloud_with_cer(xyz: np.ndarray, rgb: np.ndarray, cer: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(M + K, 6) float32 scene rows then the CER's (black), and their labels, written into one array."""
    count = len(xyz) + (0 if cer is None else len(cer))
    points = np.zeros((count, 6), dtype=np.float32)
    points[: len(xyz), :3] = xyz
    points[: len(xyz), 3:] = rgb
    labels = np.full(count, LABEL_SCENE, dtype=np.uint8)
    if cer is not None:
        points[len(xyz):, :3] = cer
        labels[len(xyz):] = LABEL_CER
    return points, labels
