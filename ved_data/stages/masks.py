"""masks: the embodiment (hand + forearm) mask per frame, dilated, stored compactly.

Seeded at the 3-D landmarks and grown over depth-continuous pixels, bounded near the hand's
skeleton so a grasped object is not swallowed, and followed along the forearm (see
`ved_data.perception.masks`). A frame whose 3-D fit was rejected still has its 2-D landmarks, and
gets its mask from them. A frame with no landmarks at all takes the union of the nearest masks
before and after it (within `MAX_BORROW_FRAMES`), because the actions stage may fill its pose
over the gap and the hand must not stay in that frame's cloud; beyond that it stays empty.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from ved_data import artifacts
from ved_data.capture import CaptureMeta, read_color, read_depth_raw
from ved_data.perception.backends import get_mask_backend
from ved_data.perception.mask_codec import PackedMaskStore
from ved_data.perception.mask_consistency import check_mask_consistency, fill_from_neighbours
from ved_data.perception.masks import MaskConfig
from ved_data.prefetch import frame_threads, prefetched
from ved_data.recipe import Recipe
from ved_data.stages.base import RunOptions, Stage, StageContext


MAX_BORROW_FRAMES = 5
SCRATCH_FILE = "masks-scratch.bits"


def borrow_neighbour_masks(masks: np.ndarray, measured: np.ndarray, max_frames: int) -> np.ndarray:
    """Fill (in place) each unmeasured frame with the union of the nearest measured masks before and
    after it that lie within `max_frames`; returns which frames were filled.

    masks: (T, H, W) bool; measured: (T,) bool.
    """
    return fill_from_neighbours(masks, measured, ~measured, max_frames)


DEFAULT_MASK_BACKEND = "depth_region"


def mask_backend_settings(recipe: Recipe) -> tuple[str, dict[str, Any]]:
    """(backend name, its options) from the recipe's `[masks]` section (`backend` defaults to depth_region)."""
    options = dict(recipe.masks)
    return options.pop("backend", DEFAULT_MASK_BACKEND), options


def make_mask_backend(recipe: Recipe, episode: str):
    """The configured mask backend; string options may name the episode as `{episode}`."""
    name, options = mask_backend_settings(recipe)
    if name == DEFAULT_MASK_BACKEND:
        return get_mask_backend(name, config=MaskConfig(**options))
    return get_mask_backend(name, **{k: v.format(episode=episode) if isinstance(v, str) else v for k, v in options.items()})


class MasksStage(Stage):
    name = "masks"
    version = 5
    depends_on = ("ingest", "hands")

    def params(self, recipe: Recipe, options: RunOptions) -> dict[str, Any]:
        name, backend_options = mask_backend_settings(recipe)
        if name == DEFAULT_MASK_BACKEND:
            backend_options = dataclasses.asdict(MaskConfig(**backend_options))
        return {"backend": name, "options": backend_options}

    def run(self, ctx: StageContext) -> None:
        meta = CaptureMeta.model_validate_json((ctx.inputs["ingest"] / artifacts.CAPTURE_COPY).read_text())
        frames = artifacts.load_table(ctx.inputs["ingest"] / artifacts.FRAMES_TABLE)
        hands = artifacts.load_table(ctx.inputs["hands"] / artifacts.LANDMARKS_TABLE)
        camera = meta.camera
        K = (camera.fx, camera.fy, camera.cx, camera.cy)
        backend = make_mask_backend(ctx.recipe, ctx.episode.name if ctx.episode else "")
        needs_landmarks = backend.name != "precomputed"
        # Frames are packed as they are made (an on-disk scratch file, dropped at the end).
        masks = PackedMaskStore(ctx.output / SCRATCH_FILE, len(frames["frame_index"]), camera.height, camera.width)
        methods: Counter = Counter()
        has_landmarks = np.isfinite(hands["landmarks_px"]).all(axis=2).any(axis=1)
        depth_scale = np.float32(meta.depth_scale)

        def mask_of(row: int):
            """One frame's mask, decoded and computed on a worker thread (frames are independent)."""
            index = int(frames["frame_index"][row])
            depth = read_depth_raw(Path(frames["depth_path"][row]), index).astype(np.float32) * depth_scale
            color = read_color(Path(frames["color_path"][row]), index)
            return backend.mask(index, depth, hands["landmarks_px"][row], hands["landmarks_cam"][row], K, color=color)

        rows = [row for row in range(len(frames["frame_index"])) if has_landmarks[row] or not needs_landmarks]
        threads = frame_threads() if getattr(backend, "thread_safe", False) else 1
        for row, (mask, info) in zip(rows, prefetched(mask_of, rows, ahead=2 * threads, workers=threads)):
            masks[row] = mask
            methods[info.method] += 1
        measured = has_landmarks if needs_landmarks else np.ones_like(has_landmarks)
        consistency = check_mask_consistency(masks, measured)
        borrowed = borrow_neighbour_masks(masks, measured, MAX_BORROW_FRAMES)
        methods["borrowed_from_neighbours"] = int(borrowed.sum())
        methods["empty"] = int((~measured & ~borrowed).sum())
        methods["untrusted"] = int((measured & ~consistency.trusted).sum())
        methods["repaired_from_neighbours"] = int(consistency.repaired.sum())
        masks.write(ctx.output / artifacts.MASKS_FILE)
        areas = masks.areas()
        masks.close()
        artifacts.write_table(ctx.output / artifacts.MASK_FRAMES_TABLE, {
            "frame_index": np.asarray(frames["frame_index"], dtype=np.int64),
            # Only a measured mask that agrees with its neighbours may lend its unmasked pixels to
            # the background; repaired and borrowed masks cover the arm but are not evidence.
            "mask_trusted": consistency.trusted & measured,
            "mask_repaired": consistency.repaired,
            "mask_borrowed": borrowed,
            "mask_px": areas,
            "area_change": consistency.area_change,
            "overlap": consistency.overlap,
        })
        for method, count in methods.items():
            ctx.count(f"mask_{method}", count)
        ctx.count("mask_px_mean", int(areas.sum() / max(1, int((areas > 0).sum()))))
        if meta.cameras:  # extra cameras: their masks from the reference's (none in a one-camera capture)
            from ved_data.multicam.masks import write_camera_masks

            name, options = mask_backend_settings(ctx.recipe)
            config = MaskConfig(**options) if name == DEFAULT_MASK_BACKEND else None
            for key, value in write_camera_masks(ctx.output, ctx.inputs["ingest"], meta, frames, hands, config).items():
                ctx.count(key, value)
