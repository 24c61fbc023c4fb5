"""export: write the canonicalized episodes as one LeRobot v3 dataset.

Built with lerobot's own writer (`LeRobotDataset.create` / `add_frame` / `save_episode` /
`finalize`), so whatever lerobot reads, trains on, edits or pushes works on it unchanged. The
dataset lives inside the stage's artifact folder (`dataset/`); `--output` publishes a copy.
ved-data's provenance (version, recipe hash, variant, CER design, intrinsics, crop, counts) goes
to `meta/ved_data.json` beside lerobot's own metadata.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from ved_data import __version__, artifacts
from ved_data.capture import CaptureMeta, read_color
from ved_data.errors import StageError
from ved_data.export.cloud_stats import per_channel_cloud_stats
from ved_data.native_output import captured_native_output
from ved_data.export.lerobot_features import ACTION_NAMES, BACKGROUND_SUFFIX, dataset_features, pack_cloud
from ved_data.recipe import Recipe
from ved_data.stages.base import RunOptions, Stage, StageContext

logger = logging.getLogger(__name__)

DATASET_DIR = "dataset"
SUMMARY_FILE = "summary.json"
PROVENANCE_FILE = "meta/ved_data.json"


def default_repo_id(recipe: Recipe, options: RunOptions) -> str:
    design = options.cer_design or recipe.cer.design
    return options.repo_id or f"ved-data/{recipe.task.name}_{options.variant.replace('+', '_')}_{design}"


class ExportStage(Stage):
    name = "export"
    version = 2
    per_episode = False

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
        }

    def run(self, ctx: StageContext) -> None:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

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
        dataset = LeRobotDataset.create(repo_id=repo_id, fps=int(round(fps)), features=features, root=root, use_videos=True)
        image_key = f"observation.images.{recipe.export.camera_key}"
        total_frames = 0
        frames_subsampled = 0
        per_episode: dict[str, int] = {}
        global_index = 0
        lerobot_episodes = 0
        with per_channel_cloud_stats(), captured_native_output("lerobot export"):
            try:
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
                    for rows in segments:  # a long tracking gap splits an episode (recipe filter.long_gap = "split")
                        for frame_row in rows:
                            cloud_index = cloud_of_row[int(frame_row)]
                            frame_number = int(frames["frame_index"][frame_row])
                            points, labels = clouds[cloud_index]
                            flat, packed_labels, subsampled = pack_cloud(points, labels, recipe.export.num_points, seed=global_index)
                            frames_subsampled += int(subsampled)
                            state = actions["state"][frame_row].astype(np.float32)
                            frame: dict[str, Any] = {
                                image_key: views[cloud_index],
                                "action": actions["action_cam"][frame_row].astype(np.float32),
                                "point_cloud": flat,
                                "point_cloud_label": packed_labels,
                                "cer.pose": state[:9],
                                "cer.width": state[9:10],
                                "phase": np.asarray([actions["phase"][frame_row]], dtype=np.int64),
                                "recovery_eligible": np.asarray([bool(actions["recovery_eligible"][frame_row])]),
                                "task": recipe.task.description,
                            }
                            if with_state:
                                frame["observation.state"] = state
                            if options.with_depth:
                                frame[f"{image_key}_depth"] = views.depth_mm(cloud_index)[:, :, None]
                            if options.with_background:
                                if not views.has_background:
                                    raise StageError(f"{episode}: the canonical views hold no CER-free view; re-run canonicalize with --with-background")
                                frame[f"{image_key}{BACKGROUND_SUFFIX}"] = views.background(cloud_index)
                            if options.keep_original_views:
                                frame[f"original.images.{recipe.export.camera_key}"] = read_color(
                                    Path(frames["color_path"][frame_row]), frame_number
                                )
                            dataset.add_frame(frame)
                            global_index += 1
                        dataset.save_episode()
                        lerobot_episodes += 1
                    per_episode[episode] = len(kept)
                    total_frames += len(kept)
                    logger.info("exported %s: %d frames", episode, len(kept))
            finally:
                dataset.finalize()
        sort_stats_keys(root)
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
        provenance = {
            "ved_data_version": __version__,
            "recipe_hash": recipe.digest(),
            "recipe": recipe.model_dump(mode="json"),
            "variant": options.variant,
            "cer_design": options.cer_design or recipe.cer.design,
            "state": options.state,
            "camera": first.model_dump(mode="json"),
            "workspace_crop": {"min": list(recipe.workspace.min), "max": list(recipe.workspace.max)},
            "voxel_size": recipe.cloud.voxel_size,
            "action_names": ACTION_NAMES,
            "point_cloud_layout": "flattened (N, 6): xyz metres in the camera frame, rgb in [0, 1]; labels 0 pad, 1 scene, 2 CER",
            "counts": summary,
        }
        (root / PROVENANCE_FILE).write_text(json.dumps(provenance, indent=2))
        (ctx.output / SUMMARY_FILE).write_text(json.dumps(summary, indent=2))


def sort_stats_keys(root: Path) -> None:
    """Rewrite `meta/stats.json` with its keys sorted, so identical inputs give identical bytes.

    lerobot's `aggregate_stats` collects the feature keys in a set, so their order (and the file's
    bytes) changes from run to run with Python's string hashing. Written as lerobot writes it.
    """
    path = root / "meta" / "stats.json"
    if path.is_file():
        stats = json.loads(path.read_text())
        path.write_text(json.dumps(stats, indent=4, ensure_ascii=False, sort_keys=True))


def dataset_summary(export_dir: Path) -> dict[str, Any]:
    """The summary the export stage wrote (path, repo_id, episodes, frames, fps, ...)."""
    summary = json.loads((export_dir / SUMMARY_FILE).read_text())
    summary["path"] = str((export_dir / DATASET_DIR).resolve())
    return summary
