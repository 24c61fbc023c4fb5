"""`ved-data bench canonical`: the canonical stage against Open3D, export throughput, dataset size,
and the training loader on stored clouds against rebuilding clouds from RGB-D every epoch.

- ratio_vs_open3d: per-frame time of Open3D's path (`create_from_rgbd_image` → `crop` →
  `voxel_down_sample`, points and colours read back) over ours (`canonical_scene_cloud`), same
  frames, same run, one process, the two alternating, best of 7 each per frame, median over frames;
  `ratio_vs_open3d_1280x720` the same on those frames resized to the D415's 1280x720 (nearest
  neighbour, intrinsics scaled with them: the same scene seen by 3x the pixels).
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
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ved_data import api
from ved_data.capture import discover_episodes, open_episode
from ved_data.geometry.camera import CameraIntrinsics
from ved_data.geometry.pointcloud import benchmark_canonical_vs_open3d, open3d_scene_cloud
from ved_data.geometry.voxel import WorkspaceBox
from ved_data.recipe import load_recipe
from ved_data.stages.base import RunOptions
from ved_data.workspace import folder_size, read_manifest


SENSOR_SIZE = (1280, 720)  # the D415's usual mode (paper data)


def _resized(color: np.ndarray, depth: np.ndarray, intrinsics: CameraIntrinsics, size: tuple[int, int]):
    """The frame at another size (nearest neighbour, so depth stays real readings), intrinsics scaled alike."""
    import cv2

    width, height = size
    sx, sy = width / intrinsics.width, height / intrinsics.height
    scaled = replace(intrinsics, width=width, height=height, fx=intrinsics.fx * sx, fy=intrinsics.fy * sy,
                     cx=(intrinsics.cx + 0.5) * sx - 0.5, cy=(intrinsics.cy + 0.5) * sy - 0.5)
    return (cv2.resize(color, size, interpolation=cv2.INTER_NEAREST),
            cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST), scaled)


def _time_per_call(fn, calls: int) -> float:
    start = time.perf_counter()
    for i in range(calls):
        fn(i)
    return (time.perf_counter() - start) / calls


def bench_clouds(raw_root: Path, frames: int = 10, repeats: int = 7) -> dict[str, Any]:
    """Per-frame cloud time of ours vs Open3D's path on `frames` frames of the first episode, at its
    size and at 1280x720: best of `repeats` alternating runs per frame (see
    `benchmark_canonical_vs_open3d`), ratio = median over frames of the per-frame ratios."""
    recipe = load_recipe("pour_balls")
    workspace = WorkspaceBox(tuple(recipe.workspace.min), tuple(recipe.workspace.max))
    episode = open_episode(discover_episodes(raw_root)[0])
    picks = np.linspace(0, episode.num_frames - 1, min(frames, episode.num_frames)).round().astype(int)
    figures: dict[str, Any] = {}
    for suffix, size in (("", None), ("_1280x720", SENSOR_SIZE)):
        per_frame = []
        for i in picks:
            color, depth, intrinsics = episode.read_color(int(i)), episode.read_depth_m(int(i)), episode.intrinsics
            if size is not None:
                color, depth, intrinsics = _resized(color, depth, intrinsics, size)
            per_frame.append(benchmark_canonical_vs_open3d(color, depth, intrinsics, workspace, recipe.cloud.voxel_size, repeats=repeats))
        figures[f"canonical_ms_per_frame{suffix}"] = float(np.median([f["ours_min_ms"] for f in per_frame]))
        figures[f"open3d_ms_per_frame{suffix}"] = float(np.median([f["open3d_min_ms"] for f in per_frame]))
        figures[f"ratio_vs_open3d{suffix}"] = float(np.median([f["ratio_vs_open3d"] for f in per_frame]))
    figures["open3d_omp_num_threads"] = per_frame[-1]["open3d_omp_num_threads"]
    return figures


def bench_canonical(raw_root: Path, frames: int = 10, loader_samples: int = 100, workdir: Path | None = None) -> dict[str, Any]:
    figures = bench_clouds(raw_root, frames)
    episode = open_episode(discover_episodes(raw_root)[0])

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
