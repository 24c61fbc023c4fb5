"""canonical: remove the embodiment from each frame's point cloud and put the CER in its place.

P̃_t = (P_t \\ P_t^emb) ∪ C(T_t, w_t): the scene cloud is deprojected, the dilated embodiment mask
removed, cropped to the workspace and voxelized on the workspace-anchored grid; the CER of the
frame's filtered gripper pose and width is appended (label 2, black). The four variants of the
paper's ablation come from the same ingest: `mask+cer` (the method), `mask`, `cer`, `vanilla`.
The canonical RGB view for image policies is built alongside (see `ved_data.canonical_view`).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from ved_data import artifacts
from ved_data.canonical_view import canonical_depth, draw_points, episode_background, fill_embodiment, masked_median
from ved_data.capture import CaptureMeta, read_color, read_depth_raw
from ved_data.cer import CER_DESIGNS, GripperGeometry, cer_points
from ved_data.errors import StageError
from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE
from ved_data.geometry.pointcloud import canonical_scene_cloud
from ved_data.geometry.voxel import WorkspaceBox
from ved_data.recipe import Recipe
from ved_data.stages.base import RunOptions, Stage, StageContext

logger = logging.getLogger(__name__)

VARIANTS = ("mask+cer", "mask", "cer", "vanilla")
MAX_BACKGROUND_FRAMES = 60
MM_PER_M = 1000.0


def gripper_geometry(recipe: Recipe) -> GripperGeometry:
    g = recipe.gripper
    return GripperGeometry(finger_size=tuple(g.finger_size), bar_thickness=g.bar_thickness, max_width=g.max_width)


class CanonicalStage(Stage):
    name = "canonical"
    version = 2
    depends_on = ("ingest", "masks", "actions")

    def params(self, recipe: Recipe, options: RunOptions) -> dict[str, Any]:
        return {
            "variant": options.variant,
            "cer_design": options.cer_design or recipe.cer.design,
            "voxel_size": recipe.cloud.voxel_size,
            "workspace": [list(recipe.workspace.min), list(recipe.workspace.max)],
            "gripper": recipe.gripper.model_dump(mode="json"),
        }

    def run(self, ctx: StageContext) -> None:
        recipe, options = ctx.recipe, ctx.options
        if options.variant not in VARIANTS:
            raise StageError(f"unknown variant {options.variant!r}; choose one of {', '.join(VARIANTS)}")
        design = options.cer_design or recipe.cer.design
        if design not in CER_DESIGNS:
            raise StageError(f"unknown CER design {design!r}; choose one of {', '.join(CER_DESIGNS)}")
        remove_embodiment = options.variant in ("mask+cer", "mask")
        add_cer = options.variant in ("mask+cer", "cer")
        meta = CaptureMeta.model_validate_json((ctx.inputs["ingest"] / artifacts.CAPTURE_COPY).read_text())
        intrinsics = meta.camera.intrinsics()
        frames = artifacts.load_table(ctx.inputs["ingest"] / artifacts.FRAMES_TABLE)
        actions = artifacts.load_table(ctx.inputs["actions"] / artifacts.ACTIONS_TABLE)
        masks = artifacts.load_masks(ctx.inputs["masks"] / artifacts.MASKS_FILE)
        kept = np.flatnonzero(actions["kept"])
        if len(kept) == 0:
            raise StageError("no tracked frames to canonicalize (the hand was never found)")
        workspace = WorkspaceBox(tuple(recipe.workspace.min), tuple(recipe.workspace.max))
        geometry = gripper_geometry(recipe)
        voxel = recipe.cloud.voxel_size

        def load(row: int) -> tuple[np.ndarray, np.ndarray]:
            index = int(frames["frame_index"][row])
            color = read_color(Path(frames["color_path"][row]), index)
            depth = read_depth_raw(Path(frames["depth_path"][row]), index).astype(np.float32) * np.float32(meta.depth_scale)
            return color, depth

        background = seen = background_depth = None
        decoded: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        if remove_embodiment:
            sample = np.unique(kept[np.linspace(0, len(kept) - 1, min(len(kept), MAX_BACKGROUND_FRAMES)).round().astype(int)])
            decoded = {int(r): load(int(r)) for r in sample}  # reused by the loop below: decode once
            background, seen = episode_background(np.stack([c for c, _ in decoded.values()]), masks[sample])
            background_depth, _ = masked_median(np.stack([d for _, d in decoded.values()]), masks[sample])

        clouds, labels, views, depth_views = [], [], [], []
        for row in kept:
            color, depth = decoded.pop(int(row), None) or load(int(row))
            mask = masks[row] if remove_embodiment else None
            xyz, rgb = canonical_scene_cloud(color, depth, intrinsics, mask, workspace, voxel)
            cloud = [np.concatenate([xyz, rgb], axis=1)]
            label = [np.full(len(xyz), LABEL_SCENE, dtype=np.uint8)]
            view = fill_embodiment(color, masks[row], background, seen) if remove_embodiment else color
            cer = None
            if add_cer:
                pose = actions["pose"][row].astype(np.float64)
                width = float(actions["width"][row])
                cer = cer_points(pose, width, design=design, geometry=geometry, voxel_size=voxel)
                cloud.append(np.concatenate([cer, np.zeros_like(cer)], axis=1).astype(np.float32))
                label.append(np.full(len(cer), LABEL_CER, dtype=np.uint8))
                occluding = ~masks[row] if remove_embodiment else None
                view = draw_points(view, depth, cer, intrinsics, voxel, occluding=occluding)
            clouds.append(np.concatenate(cloud, axis=0))
            labels.append(np.concatenate(label))
            views.append(view)
            view_depth = canonical_depth(depth, mask, background_depth, cer, intrinsics, voxel)
            depth_views.append(np.round(view_depth * MM_PER_M).clip(0, np.iinfo(np.uint16).max).astype(np.uint16))
            ctx.count("scene_points_total", len(xyz))
        artifacts.write_clouds(ctx.output / artifacts.CLOUDS_FILE, frames["frame_index"][kept], clouds, labels)
        np.savez_compressed(ctx.output / artifacts.VIEWS_FILE, images=np.stack(views), depth_mm=np.stack(depth_views))
        ctx.count("frames", len(kept))
