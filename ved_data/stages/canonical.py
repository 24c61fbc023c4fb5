"""canonical: remove the embodiment from each frame's point cloud and put the CER in its place.

P̃_t = (P_t \\ P_t^emb) ∪ C(T_t, w_t): the scene cloud is deprojected, the dilated embodiment mask
removed, cropped to the workspace and voxelized on the workspace-anchored grid; the CER of the
frame's filtered gripper pose and width is appended (label 2, black). The four variants of the
paper's ablation come from the same ingest: `mask+cer` (the method), `mask`, `cer`, `vanilla`.
The canonical RGB view for image policies is built alongside (see `ved_data.canonical_view`).
With extra cameras the scene cloud is fused over all of them in the reference frame
(`ved_data.multicam.fusion`); the view stays the reference camera's.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ved_data import artifacts
from ved_data.canonical_frame import VARIANTS, FrameSettings, canonicalize_frame
from ved_data.canonical_view import episode_background, masked_median
from ved_data.capture import CaptureMeta, read_color, read_depth_raw
from ved_data.cer import CER_DESIGNS, GripperGeometry
from ved_data.errors import StageError
from ved_data.geometry.voxel import WorkspaceBox
from ved_data.prefetch import frame_threads, prefetched
from ved_data.recipe import Recipe
from ved_data.stages.base import RunOptions, Stage, StageContext

logger = logging.getLogger(__name__)

# Frames sampled (evenly over the kept, mask-trusted frames) for the per-pixel background median:
# enough that a pixel the hand covers in a minority of frames is seen in some, few enough that the
# median costs little next to the per-frame work.
BACKGROUND_FRAMES = 15


def gripper_geometry(recipe: Recipe) -> GripperGeometry:
    g = recipe.gripper
    return GripperGeometry(finger_size=tuple(g.finger_size), bar_thickness=g.bar_thickness, max_width=g.max_width)


def trusted_mask_frames(masks_dir: Path, frame_index: np.ndarray) -> np.ndarray:
    """(T,) bool: which frames' masks may be trusted, from the masks stage's optional
    `mask_frames.parquet` (`frame_index`, `mask_trusted`); all True when it does not exist."""
    path = masks_dir / artifacts.MASK_FRAMES_TABLE
    if not path.is_file():
        return np.ones(len(frame_index), dtype=bool)
    table = artifacts.load_table(path)
    by_frame = dict(zip(np.asarray(table["frame_index"]).tolist(), np.asarray(table["mask_trusted"], dtype=bool).tolist()))
    missing = [int(i) for i in frame_index if int(i) not in by_frame]
    if missing:
        raise StageError(f"{path}: no mask_trusted entry for frame {missing[0]}")
    return np.asarray([by_frame[int(i)] for i in frame_index], dtype=bool)


def background_rows(kept: np.ndarray, trusted: np.ndarray) -> np.ndarray:
    """Rows sampled for the background: evenly spread over the kept frames whose masks are trusted."""
    candidates = kept[trusted[kept]]
    if len(candidates) == 0:
        return candidates
    picks = np.linspace(0, len(candidates) - 1, min(len(candidates), BACKGROUND_FRAMES)).round().astype(int)
    return np.unique(candidates[picks])


def episode_view_background(
    masks_dir: Path,
    frame_index: np.ndarray,
    kept: np.ndarray,
    load: Callable[[int], tuple[np.ndarray, np.ndarray]],
    shape: tuple[int, int],
    with_depth: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, dict[int, tuple[np.ndarray, np.ndarray]]]:
    """The episode's background for the canonical view: colour, seen, depth (with `with_depth`), and
    the decoded (colour, depth) of the sampled rows, which the frame loop reuses (decode once).

    `load(row)` decodes one row's (colour, depth in metres)."""
    trusted = trusted_mask_frames(masks_dir, frame_index)
    sample = background_rows(kept, trusted)
    wanted = set(sample.tolist())
    sample_masks = {row: mask for row, mask in enumerate(artifacts.iter_masks(masks_dir / artifacts.MASKS_FILE)) if row in wanted}
    threads = frame_threads()
    decoded = dict(zip(sample.tolist(), prefetched(load, sample.tolist(), ahead=2 * threads, workers=threads)))
    background_depth = None
    if len(sample):
        stacked_masks = np.stack([sample_masks[int(r)] for r in sample])
        background, seen = episode_background(np.stack([c for c, _ in decoded.values()]), stacked_masks)
        if with_depth:
            background_depth, _ = masked_median(np.stack([d for _, d in decoded.values()]), stacked_masks)
    else:  # no trusted mask anywhere: every embodiment pixel is inpainted
        background = np.zeros((*shape, 3), dtype=np.uint8)
        seen = np.zeros(shape, dtype=bool)
        if with_depth:
            background_depth = np.zeros(shape, dtype=np.float32)
    return background, seen, background_depth, decoded


class CanonicalStage(Stage):
    name = "canonical"
    # 3: background median over <= 15 mask-trusted frames (was 60, all frames trusted); clouds and
    #    views written frame by frame as raw arrays / patches; the depth view only with --with-depth.
    version = 4
    depends_on = ("ingest", "masks", "actions")

    def params(self, recipe: Recipe, options: RunOptions) -> dict[str, Any]:
        return {
            "variant": options.variant,
            "cer_design": options.cer_design or recipe.cer.design,
            "voxel_size": recipe.cloud.voxel_size,
            "workspace": [list(recipe.workspace.min), list(recipe.workspace.max)],
            "gripper": recipe.gripper.model_dump(mode="json"),
            "with_depth": options.with_depth,
            # Only when asked for, so that the cache keys of runs without it stay what they were.
            **({"with_background": True} if options.with_background else {}),
        }

    def run(self, ctx: StageContext) -> None:
        recipe, options = ctx.recipe, ctx.options
        if options.variant not in VARIANTS:
            raise StageError(f"unknown variant {options.variant!r}; choose one of {', '.join(VARIANTS)}")
        design = options.cer_design or recipe.cer.design
        if design not in CER_DESIGNS:
            raise StageError(f"unknown CER design {design!r}; choose one of {', '.join(CER_DESIGNS)}")
        meta = CaptureMeta.model_validate_json((ctx.inputs["ingest"] / artifacts.CAPTURE_COPY).read_text())
        intrinsics = meta.camera.intrinsics()
        frames = artifacts.load_table(ctx.inputs["ingest"] / artifacts.FRAMES_TABLE)
        actions = artifacts.load_table(ctx.inputs["actions"] / artifacts.ACTIONS_TABLE)
        masks_path = ctx.inputs["masks"] / artifacts.MASKS_FILE
        kept = np.flatnonzero(actions["kept"])
        if len(kept) == 0:
            raise StageError("no tracked frames to canonicalize (the hand was never found)")
        workspace = WorkspaceBox(tuple(recipe.workspace.min), tuple(recipe.workspace.max))
        settings = FrameSettings.for_variant(options.variant, workspace, recipe.cloud.voxel_size, design,
                                             gripper_geometry(recipe), options.with_depth)
        remove_embodiment = settings.remove_embodiment
        depth_scale = np.float32(meta.depth_scale)

        def load(row: int) -> tuple[np.ndarray, np.ndarray]:
            index = int(frames["frame_index"][row])
            color = read_color(Path(frames["color_path"][row]), index)
            depth = read_depth_raw(Path(frames["depth_path"][row]), index).astype(np.float32) * depth_scale
            return color, depth

        background = seen = background_depth = None
        decoded: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        if remove_embodiment:
            background, seen, background_depth, decoded = episode_view_background(
                ctx.inputs["masks"], frames["frame_index"], kept, load, intrinsics.shape, options.with_depth)
            ctx.count("background_frames", len(decoded))

        fusion = None
        if meta.cameras:  # extra cameras: the scene cloud fused over all of them (none in a one-camera capture)
            from ved_data.multicam.fusion import CameraFusion

            fusion = CameraFusion(ctx.inputs["ingest"], ctx.inputs["masks"], meta, settings)
        kept_set = set(kept.tolist())
        written = 0

        def kept_frames():
            """(row, mask, decoded frame or None) of every kept row, in order, on the caller's thread
            (the mask stream is read in order; frames the background sampled are decoded already)."""
            for row, frame_mask in enumerate(artifacts.iter_masks(masks_path)):
                if row in kept_set:
                    yield row, frame_mask, decoded.pop(row, None)

        def canonical_of(item):
            """One frame decoded and canonicalized on a worker thread (frames are independent)."""
            row, frame_mask, frame_data = item
            color, depth = frame_data or load(row)
            pose = width = None
            if settings.add_cer:
                pose, width = actions["pose"][row].astype(np.float64), float(actions["width"][row])
            frame = canonicalize_frame(color, depth, intrinsics, frame_mask, pose, width, settings,
                                       background, seen, background_depth)
            return row, color, depth, frame

        threads = frame_threads()
        with artifacts.CloudWriter(ctx.output / artifacts.CLOUDS_FILE) as clouds, \
                artifacts.ViewWriter(ctx.output / artifacts.VIEWS_FILE, meta.depth_scale, options.with_depth, options.with_background) as views:
            for row, color, depth, frame in prefetched(canonical_of, kept_frames(), ahead=2 * threads, workers=threads):
                if fusion is not None:  # in frame order: the fusion reads the other cameras' mask streams in order
                    frame = fusion.fuse(row, frame, color, depth, intrinsics)
                frame_number = int(frames["frame_index"][row])
                clouds.add(frame_number, frame.points, frame.labels)
                depth_view_mm = raw_depth_mm = None
                if options.with_depth:
                    depth_view_mm, raw_depth_mm = artifacts.depth_to_mm(frame.view_depth), artifacts.depth_to_mm(depth)
                views.add(frame_number, Path(frames["color_path"][row]), Path(frames["depth_path"][row]),
                          frame.view, color, depth_view_mm, raw_depth_mm,
                          frame.cer_free_view if options.with_background else None)
                ctx.count("scene_points_total", frame.scene_points)
                written += 1
        if written != len(kept):
            raise StageError(f"{masks_path}: the mask stream holds fewer frames than the episode's {len(frames['frame_index'])}")
        ctx.count("frames", len(kept))
        for name, value in (fusion.counts.items() if fusion is not None else ()):
            ctx.count(name, value)
