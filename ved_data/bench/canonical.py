"""`ved-data bench canonical`: the canonical stage against Open3D, export throughput, dataset size,
and the training loader on stored clouds against rebuilding clouds from RGB-D every epoch.

- ratio_vs_open3d: per-frame time of Open3D's path (`create_from_rgbd_image` → `crop` →
  `voxel_down_sample`) over ours (`canonical_scene_cloud`), same frames, same run, one process.
- export_fps: frames / seconds of the export stage (LeRobot writer incl. video encoding).
- bytes_per_frame: the dataset folder's size / frames.
- loader_ratio_vs_rise_rebuild: samples/s of what training reads — `LeRobotDataset[i]` with a
  20-step action chunk, through ved-data's lerobot reading fixes, on the export without its RGB view —
  against RISE's per-sample rebuild of the same frames (PIL decode, Open3D `create_from_rgbd_image`,
  `voxel_down_sample`, crop); `loader_ratio_vs_rise_rebuild_with_rgb_view` also decodes the RGB view.
  `ved-data bench loader` has the full before/after table (`ved_data/bench/loader.py`).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ved_data import api
from ved_data.capture import discover_episodes, open_episode
from ved_data.geometry.pointcloud import benchmark_canonical_vs_open3d, open3d_scene_cloud
from ved_data.geometry.voxel import WorkspaceBox
from ved_data.recipe import load_recipe
from ved_data.stages.base import RunOptions
from ved_data.workspace import folder_size, read_manifest


def _time_per_call(fn, calls: int) -> float:
    start = time.perf_counter()
    for i in range(calls):
        fn(i)
    return (time.perf_counter() - start) / calls


def bench_canonical(raw_root: Path, frames: int = 10, loader_samples: int = 100, workdir: Path | None = None) -> dict[str, Any]:
    recipe = load_recipe("pour_balls")
    workspace = WorkspaceBox(tuple(recipe.workspace.min), tuple(recipe.workspace.max))
    episode = open_episode(discover_episodes(raw_root)[0])
    picks = np.linspace(0, episode.num_frames - 1, min(frames, episode.num_frames)).round().astype(int)
    per_frame = [
        benchmark_canonical_vs_open3d(episode.read_color(int(i)), episode.read_depth_m(int(i)), episode.intrinsics,
                                      workspace, recipe.cloud.voxel_size, repeats=5)
        for i in picks
    ]
    figures: dict[str, Any] = {
        "canonical_ms_per_frame": float(np.median([f["ours_ms"] for f in per_frame])),
        "open3d_ms_per_frame": float(np.median([f["open3d_ms"] for f in per_frame])),
    }
    figures["ratio_vs_open3d"] = figures["open3d_ms_per_frame"] / figures["canonical_ms_per_frame"]

    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        ws = Path(tmp) / "ws"
        api.ingest(raw_root, "pour_balls", ws)
        result = api.canonicalize(ws, RunOptions())
        export_outcome = result.report.episodes[-1].outcomes[0]
        manifest = read_manifest(export_outcome.path) or {}
        total = result.summary["frames"]
        figures["export_fps"] = total / max(float(manifest.get("seconds", 0.0)), 1e-9)
        figures["bytes_per_frame"] = folder_size(result.dataset_path) / max(total, 1)
        figures["dataset_frames"] = total

        from ved_data.bench.loader import loader_vs_rise_rebuild, raw_frames_of_rows

        loader = loader_vs_rise_rebuild(result.dataset_path, result.summary["repo_id"], raw_frames_of_rows(result), loader_samples)
        figures.update({f"loader_{name}": value for name, value in loader.items()})
        meta = episode.meta
        figures["depth_scale"] = meta.depth_scale
    return figures
