"""Sharded export: one LeRobot dataset per shard of episodes, made in parallel, merged by lerobot.

The export stage writes one dataset from every episode. Past one machine that single writer is the
tail of the run, so the episodes are cut into contiguous shards (in the export's own episode order:
sorted by name), each shard is exported by the unchanged export stage (`ShardExportStage`), and the
shards are joined with lerobot's own `aggregate_datasets` (`MergedExportStage`).

What makes the merged dataset equal in content to the single-machine export:

- the order: shards are contiguous runs of the sorted episodes and are merged in that order, so
  episode k and frame i are the same in both;
- the cloud subsampling: each frame's seed is its index in the dataset, so a shard starts its
  seeds after the frames of the shards before it (`ExportStage.first_frame_index`);
- the statistics: lerobot aggregates per-episode statistics in both cases (the same function);
  only the floating-point order of that aggregation differs. The exception is the dataset-wide
  positions `index` and `episode_index`, which each shard counts from 0 and lerobot's merge
  renumbers without touching their statistics: those are recomputed from the merged positions
  (`restore_position_stats`), as the single-machine writer computes them;
- `meta/ved_data.json`: the first shard's provenance (its camera is the first episode's) with the
  counts of the whole dataset.

The files themselves are laid out by lerobot's merge (video and parquet files concatenated), so
the artifact is not byte-identical to a single-machine export; its cache key is the export's own
(`MergedExportStage` has the export's name, version and parameters), so a later run on either
engine finds it done.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ved_data import artifacts
from ved_data.errors import StageError
from ved_data.native_output import captured_native_output
from ved_data.pipeline import StageOutcome, run_stage
from ved_data.recipe import Recipe
from ved_data.stages.base import RunOptions, StageContext
from ved_data.stages.export import DATASET_DIR, PROVENANCE_FILE, SUMMARY_FILE, ExportStage, default_repo_id, sort_stats_keys
from ved_data.workspace import Workspace

logger = logging.getLogger(__name__)

SHARDS_STAGE_DIR = "export-shards"
"""Where shard datasets are cached: `<workspace>/datasets/<name>/export-shards/<key>/`."""


@dataclass(frozen=True)
class Shard:
    episodes: tuple[str, ...]
    first_frame_index: int


def plan_shards(frames_per_episode: dict[str, int], count: int) -> list[Shard]:
    """Cut the episodes (in sorted order) into at most `count` contiguous shards of similar frame counts."""
    episodes = sorted(frames_per_episode)
    frames = np.array([frames_per_episode[e] for e in episodes], dtype=np.int64)
    before = np.concatenate([[0], np.cumsum(frames)[:-1]])
    total = max(int(frames.sum()), 1)
    count = max(1, min(count, len(episodes)))
    shard_of = np.minimum(before * count // total, count - 1)
    shards = []
    for index in np.unique(shard_of):
        members = np.flatnonzero(shard_of == index)
        shards.append(Shard(tuple(episodes[i] for i in members), int(before[members[0]])))
    return shards


def exported_frames(actions_artifact: Path) -> int:
    """How many frames an episode gives the dataset: its kept frames (what the export writes)."""
    return int(np.count_nonzero(artifacts.load_table(actions_artifact / artifacts.ACTIONS_TABLE)["kept"]))


class ShardExportStage(ExportStage):
    """The export stage on a subset of episodes, its cloud seeds starting at `first_frame_index`."""

    name = "export-shard"

    def __init__(self, first_frame_index: int = 0):
        self.first_frame_index = first_frame_index

    def params(self, recipe: Recipe, options: RunOptions) -> dict[str, Any]:
        return {**super().params(recipe, options), "first_frame_index": self.first_frame_index}


def shard_upstream(upstream: dict[str, tuple[Path, str]], shard: Shard) -> dict[str, tuple[Path, str]]:
    return {key: value for key, value in upstream.items() if key.split("/")[0] in shard.episodes}


def export_shard(ws_root: Path, dataset_name: str, recipe: Recipe, options: RunOptions,
                 upstream: dict[str, tuple[Path, str]], first_frame_index: int) -> StageOutcome:
    """Export one shard into its cached artifact (run on a worker; skipped when already done)."""
    ws = Workspace(Path(ws_root))
    root = ws.dataset_stage_root(dataset_name, SHARDS_STAGE_DIR)
    return run_stage(ShardExportStage(first_frame_index), ws, root, recipe, options, upstream, None, None)


ShardRunner = Callable[[list[Shard], dict[str, tuple[Path, str]]], list[StageOutcome]]
"""Exports the shards (in parallel, wherever the engine runs them) and returns their outcomes in order."""


class MergedExportStage(ExportStage):
    """The export stage's artifact, made by exporting shards with `run_shards` and merging them.

    Same name, version and parameters as `ExportStage`, hence the same cache key.
    """

    def __init__(self, shard_count: int, run_shards: ShardRunner):
        self.shard_count = shard_count
        self.run_shards = run_shards

    def run(self, ctx: StageContext) -> None:
        upstream = {key: (path, path.name) for key, path in ctx.inputs.items()}  # artifact folders are named by key
        episodes = sorted({key.split("/")[0] for key in upstream})
        frames = {episode: exported_frames(ctx.inputs[f"{episode}/actions"]) for episode in episodes}
        shards = plan_shards(frames, self.shard_count)
        logger.info("export: %d episode(s) in %d shard(s)", len(episodes), len(shards))
        outcomes = self.run_shards(shards, upstream)
        failed = [(shard, o) for shard, o in zip(shards, outcomes) if o.status == "failed"]
        if failed:
            shard, outcome = failed[0]
            raise StageError(f"export of the shard {shard.episodes[0]}..{shard.episodes[-1]} failed: {outcome.reason}")
        shard_dirs = [Path(o.path) for o in outcomes if o.path is not None]
        merge_shards(shard_dirs, ctx.output, default_repo_id(ctx.recipe, ctx.options))
        for outcome in outcomes:
            for name, value in outcome.counters.items():
                ctx.count(name, value)
        ctx.count("shards", len(shards))


def merge_shards(shard_dirs: Sequence[Path], output: Path, repo_id: str) -> None:
    """Join the shards' datasets (in order) with lerobot's `aggregate_datasets` into `output/dataset`,
    with ved-data's provenance and summary for the whole."""
    from lerobot.datasets.aggregate import aggregate_datasets

    roots = [shard / DATASET_DIR for shard in shard_dirs]
    root = output / DATASET_DIR
    with captured_native_output("lerobot merge"):
        aggregate_datasets(repo_ids=[repo_id] * len(roots), aggr_repo_id=repo_id, roots=roots, aggr_root=root)
    restore_position_stats(root, repo_id)
    sort_stats_keys(root)
    summary = merged_summary([json.loads((shard / SUMMARY_FILE).read_text()) for shard in shard_dirs])
    provenance = json.loads((roots[0] / PROVENANCE_FILE).read_text())
    provenance["counts"] = summary
    (root / PROVENANCE_FILE).write_text(json.dumps(provenance, indent=2))
    (output / SUMMARY_FILE).write_text(json.dumps(summary, indent=2))


def merged_summary(summaries: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The export summary of the whole dataset from those of its shards (in order)."""
    first = summaries[0]
    summary = dict(first)
    for field in ("episodes", "source_episodes", "frames", "frames_subsampled"):
        summary[field] = sum(s[field] for s in summaries)
    summary["frames_per_episode"] = {e: n for s in summaries for e, n in s["frames_per_episode"].items()}
    return summary


POSITION_KEYS = ("index", "episode_index")


def restore_position_stats(root: Path, repo_id: str) -> None:
    """Rewrite the `index` / `episode_index` statistics of `meta/stats.json` from the merged numbering.

    Computed per episode with lerobot's `compute_episode_stats` over the positions the writer gives
    an episode (`np.arange` of its frames, its episode index repeated) and aggregated with lerobot's
    `aggregate_stats`: what a single-machine export holds.
    """
    from lerobot.datasets.compute_stats import aggregate_stats, compute_episode_stats
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.datasets.io_utils import write_stats

    meta = LeRobotDatasetMetadata(repo_id, root=root)
    episodes = meta.episodes
    features = {key: meta.features[key] for key in POSITION_KEYS}
    per_episode = []
    for start, stop, episode in zip(episodes["dataset_from_index"], episodes["dataset_to_index"], episodes["episode_index"]):
        positions = {"index": np.arange(start, stop), "episode_index": np.full((stop - start,), episode)}
        per_episode.append(compute_episode_stats(positions, features))
    stats = dict(meta.stats)
    stats.update(aggregate_stats(per_episode))
    write_stats(stats, root)
