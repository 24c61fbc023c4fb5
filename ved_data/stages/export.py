"""export: write the canonicalized episodes as one LeRobot v3 dataset.

Built with lerobot's own writer (`LeRobotDataset.create` / `add_frame` / `save_episode` /
`finalize`), so whatever lerobot reads, trains on, edits or pushes works on it unchanged; the
writer is lerobot's with bounded memory and no PNG round trip (`ved_data.export.episode_writer`). The
dataset lives inside the stage's artifact folder (`dataset/`); `--output` publishes a copy.
ved-data's provenance (version, recipe hash, variant, CER design, intrinsics, crop, counts) goes
to `meta/ved_data.json` beside lerobot's own metadata.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ved_data import artifacts
from ved_data.capture import CaptureMeta, read_color
from ved_data.errors import StageError
from ved_data.export.lerobot_features import BACKGROUND_SUFFIX, dataset_features, observation_features, pack_cloud
from ved_data.prefetch import prefetched
from ved_data.export.writer import (PROVENANCE_FILE, VIDEO_ENCODER, frame_targets, lerobot_dataset_writer, sort_stats_keys,
                                    write_provenance)
from ved_data.recipe import Recipe
from ved_data.stages.base import RunOptions, Stage, StageContext

logger = logging.getLogger(__name__)

DATASET_DIR = "dataset"
SUMMARY_FILE = "summary.json"


def default_repo_id(recipe: Recipe, options: RunOptions) -> str:
    design = options.cer_design or recipe.cer.design
    return options.repo_id or f"ved-data/{recipe.task.name}_{options.variant.replace('+', '_')}_{design}"


class ExportStage(Stage):
    name = "export"
    version = 3  # 3: H.264 video, streamed to the encoder (no PNG), data written in row groups
    per_episode = False
    #: Seed of the first frame's cloud subsampling (each frame's seed is its index in the dataset).
    #: A shard of a sharded export (ved_data.engines.sharded_export) starts after the frames of the
    #: shards before it, so the merged dataset holds the same clouds as a single-machine export.
    first_frame_index: int = 0

    def params(self, recipe: Recipe, options: RunOptions) -> dict[str, Any]:
        return {
            "num_points": recipe.export.num_points,
            "camera_key": recipe.export.camera_key,
            "task": recipe.task.description,
            "state": options.state,
            "with_depth": options.with_depth,
            "keep_original_views": options.keep_original_views,
            **({"with_background": True} if options.with_background else {}),  # absent when off: keys unchanged
            "repo_id": default_repo_id(recipe, options),
            "recipe": recipe.digest(),
            "video_encoder": VIDEO_ENCODER,
        }

    def run(self, ctx: StageContext) -> None:
        recipe, options = ctx.recipe, ctx.options
        episodes = sorted({key.split("/")[0] for key in ctx.inputs})
        metas = {ep: CaptureMeta.model_validate_json((ctx.inputs[f"{ep}/ingest"] / artifacts.CAPTURE_COPY).read_text()) for ep in episodes}
        fps_values = {round(m.fps, 6) for m in metas.values()}
        if len(fps_values) != 1:
            raise StageError(f"episodes disagree on fps ({sorted(fps_values)}); a LeRobot dataset has one fps")
        fps = next(iter(fps_values))
        if abs(fps - round(fps)) > 1e-6:
            raise StageError(f"fps {fps} is not a whole number, which LeRobot datasets require")
        first = next(iter(metas.values())).camera
        image_shape = (first.height, first.width, 3)
        with_state = options.state != "none"
        features = dataset_features(
            recipe.export.num_points, image_shape, recipe.export.camera_key, with_state,
            options.with_depth, options.keep_original_views, options.with_background,
        )
        root = ctx.output / DATASET_DIR
        repo_id = default_repo_id(recipe, options)
        total_frames = 0
        frames_subsampled = 0
        per_episode: dict[str, int] = {}
        global_index = self.first_frame_index
        lerobot_episodes = 0
        with lerobot_dataset_writer(root, repo_id, int(round(fps)), features) as dataset:
            for episode in episodes:
                frames = artifacts.load_table(ctx.inputs[f"{episode}/ingest"] / artifacts.FRAMES_TABLE)
                actions = artifacts.load_table(ctx.inputs[f"{episode}/actions"] / artifacts.ACTIONS_TABLE)
                clouds = artifacts.CloudSequence(ctx.inputs[f"{episode}/canonical"] / artifacts.CLOUDS_FILE)
                views = artifacts.ViewSequence(ctx.inputs[f"{episode}/canonical"] / artifacts.VIEWS_FILE)
                kept = np.flatnonzero(actions["kept"])
                if len(kept) != len(clouds):
                    raise StageError(f"{episode}: {len(kept)} kept frames but {len(clouds)} clouds")
                cloud_of_row = {int(row): i for i, row in enumerate(kept)}
                segments = [np.flatnonzero(actions["segment"] == s) for s in np.unique(actions["segment"][kept])]
                images_of = frame_images(views, frames, cloud_of_row, recipe.export.camera_key, options)
                for rows in segments:  # a long tracking gap splits an episode (recipe filter.long_gap = "split")
                    for frame_row, images in zip(rows, prefetched(images_of, rows)):
                        points, labels = clouds[cloud_of_row[int(frame_row)]]
                        flat, packed_labels, subsampled = pack_cloud(points, labels, recipe.export.num_points, seed=global_index)
                        frames_subsampled += int(subsampled)
                        state = actions["state"][frame_row].astype(np.float32)
                        frame: dict[str, Any] = observation_features(
                            flat, packed_labels, images["view"], state, recipe.export.camera_key,
                            with_state, images.get("depth_view_mm"),
                        )
                        frame.update(frame_targets(actions["action_cam"][frame_row], actions["phase"][frame_row],
                                                   actions["recovery_eligible"][frame_row], recipe.task.description))
                        if options.with_background:
                            if not views.has_background:
                                raise StageError(f"{episode}: the canonical views hold no CER-free view; "
                                                 "re-run canonicalize with --with-background")
                            frame[f"observation.images.{recipe.export.camera_key}{BACKGROUND_SUFFIX}"] = images["background"]
                        if options.keep_original_views:
                            frame[f"original.images.{recipe.export.camera_key}"] = images["original"]
                        dataset.add_frame(frame)
                        global_index += 1
                    dataset.save_episode()
                    lerobot_episodes += 1
                per_episode[episode] = len(kept)
                total_frames += len(kept)
                logger.info("exported %s: %d frames", episode, len(kept))
        ctx.count("episodes", lerobot_episodes)
        ctx.count("frames", total_frames)
        ctx.count("frames_subsampled", frames_subsampled)
        summary = {
            "repo_id": repo_id,
            "episodes": lerobot_episodes,
            "source_episodes": len(episodes),
            "frames": total_frames,
            "fps": int(round(fps)),
            "frames_per_episode": per_episode,
            "frames_subsampled": frames_subsampled,
            "num_points": recipe.export.num_points,
        }
        fused = {}
        if any(meta.cameras for meta in metas.values()):  # only then: one-camera provenance stays as it was
            from ved_data.multicam.provenance import cameras_provenance

            fused = {"cameras": cameras_provenance(metas)}
        write_provenance(root, recipe, options.variant, options.cer_design or recipe.cer.design, options.state,
                         first.model_dump(mode="json"), summary, **fused)
        (ctx.output / SUMMARY_FILE).write_text(json.dumps(summary, indent=2))


def frame_images(views: artifacts.ViewSequence, frames: dict, cloud_of_row: dict[int, int], camera_key: str,
                 options: RunOptions) -> Callable[[int], dict[str, np.ndarray]]:
    """`images_of(frame_row)`: that frame's canonical view (and depth, CER-free and original views when asked).
    Decoding is most of their cost, so the export computes them a few frames ahead on one thread
    (`prefetched`; more workers measured slower here: the video encoder's threads need the cores)."""

    def images_of(frame_row: int) -> dict[str, np.ndarray]:
        cloud_index = cloud_of_row[int(frame_row)]
        images = {"view": views[cloud_index]}
        if options.with_depth:
            images["depth_view_mm"] = views.depth_mm(cloud_index)
        if options.with_background and views.has_background:
            images["background"] = views.background(cloud_index)
        if options.keep_original_views:
            images["original"] = read_color(Path(frames["color_path"][frame_row]), int(frames["frame_index"][frame_row]))
        return images

    return images_of


def dataset_summary(export_dir: Path) -> dict[str, Any]:
    """The summary the export stage wrote (path, repo_id, episodes, frames, fps, ...)."""
    summary = json.loads((export_dir / SUMMARY_FILE).read_text())
    summary["path"] = str((export_dir / DATASET_DIR).resolve())
    return summary
