"""`ved-data bench canonical`: the canonical stage against Open3D, export throughput, dataset size,
and the training loader on stored clouds against rebuilding clouds from RGB-D every epoch.

- ratio_vs_open3d: per-frame time of Open3D's path (`create_from_rgbd_image` → `crop` →
  `voxel_down_sample`) over ours (`canonical_scene_cloud`), same frames, same run, one process;
  `ratio_vs_open3d_1280x720` the same on those frames resized to the D415's 1280x720 (nearest
  neighbour, intrinsics scaled with them: the same scene seen by 3x the pixels).
- export_fps: frames / seconds of the export stage (LeRobot writer incl. video encoding).
- bytes_per_frame: the dataset folder's size / frames.
- loader_ratio_vs_rebuild: samples/s reading the stored `point_cloud` rows of the dataset against
  samples/s of what a RISE-style loader does per sample each epoch (decode the colour and depth
  files, deproject, crop, voxelize with Open3D).
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ved_data import api, artifacts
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


def bench_canonical(raw_root: Path, frames: int = 10, loader_samples: int = 100, workdir: Path | None = None) -> dict[str, Any]:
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
            per_frame.append(benchmark_canonical_vs_open3d(color, depth, intrinsics, workspace, recipe.cloud.voxel_size, repeats=5))
        figures[f"canonical_ms_per_frame{suffix}"] = float(np.median([f["ours_ms"] for f in per_frame]))
        figures[f"open3d_ms_per_frame{suffix}"] = float(np.median([f["open3d_ms"] for f in per_frame]))
        figures[f"ratio_vs_open3d{suffix}"] = figures[f"open3d_ms_per_frame{suffix}"] / figures[f"canonical_ms_per_frame{suffix}"]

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

        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        dataset = LeRobotDataset(result.summary["repo_id"], root=result.dataset_path)
        table = dataset.hf_dataset.with_format("numpy", columns=["point_cloud", "point_cloud_label"])
        n = len(table)
        stored = _time_per_call(lambda i: table[i % n]["point_cloud"].reshape(-1, 6), loader_samples)
        frames_table = artifacts.load_table(result.report.episodes[0].artifact("ingest")[0] / artifacts.FRAMES_TABLE)
        meta = episode.meta

        def rebuild(i: int) -> np.ndarray:
            row = i % len(frames_table["frame_index"])
            color = episode.read_color(row)
            depth = episode.read_depth_m(row)
            return open3d_scene_cloud(color, depth, episode.intrinsics, workspace, recipe.cloud.voxel_size)[0]

        rebuild_s = _time_per_call(rebuild, max(10, loader_samples // 5))
        figures["loader_stored_samples_per_s"] = 1.0 / stored
        figures["loader_rebuild_samples_per_s"] = 1.0 / rebuild_s
        figures["loader_ratio_vs_rebuild"] = rebuild_s / stored
        figures["depth_scale"] = meta.depth_scale
    return figures
