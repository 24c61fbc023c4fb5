"""`ved-data bench loader`: how fast training reads the export through lerobot, against RISE rebuilding clouds.

Every figure is samples per second, measured in one process on the same frames (a fixed shuffled
order of dataset rows; the RISE rebuild reads the raw files those rows were made from):

- `rise_rebuild`: RISE's per-sample loader logic — PIL decode of colour and depth, Open3D
  `create_from_rgbd_image`, `voxel_down_sample`, workspace crop — the work a policy that stores only
  RGB-D repeats every sample of every epoch.
- `before_*`: lerobot as installed, without ved-data's reading fixes: `hf_dataset[i]` (the cloud
  only), `LeRobotDataset[i]` without and with a 20-step action chunk.
- `after_*`: the same reads with `ved_data.export.lerobot_reading` installed.
- `after_item_chunk_cloud_only`: `LeRobotDataset[i]` with the chunk on the export without its RGB
  view (removed with lerobot's own `remove_feature`): what a point-cloud policy such as RISE
  reads. The `after_item_chunk` figure also decodes the canonical RGB view (lerobot's video path).
- `dataloader_{0,2}_workers[_cloud_only]`: a torch `DataLoader` (batch `batch_size`) over those datasets.
- `ratio_vs_rise_rebuild`: `after_item_chunk_cloud_only / rise_rebuild`, the point-cloud path;
  `ratio_vs_rise_rebuild_with_rgb_view`: `after_item_chunk / rise_rebuild`.

Run it on one core for the figures docs/datasets.md quotes:
`OMP_NUM_THREADS=1 taskset -c 0 ved-data bench loader --json`.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ved_data import api, artifacts
from ved_data.capture import CaptureMeta
from ved_data.export.lerobot_reading import install, is_installed, lerobot_reading_fixes, uninstall
from ved_data.stages.base import RunOptions
from ved_data.workspace import folder_size

logger = logging.getLogger(__name__)

CHUNK_STEPS = 20  # paper: 20-step absolute action chunks
TASK = "pour_balls"


@dataclass(frozen=True)
class RawFrame:
    """The raw files one dataset row was made from, and what RISE needs to rebuild its cloud."""

    color_path: Path
    depth_path: Path
    meta: CaptureMeta


def rate(read: Callable[[int], Any], order: np.ndarray, samples: int) -> float:
    """Samples per second of `read(order[k])` over `samples` reads (one untimed warm-up read first)."""
    read(int(order[0]))
    start = time.perf_counter()
    for k in range(samples):
        read(int(order[k % len(order)]))
    return samples / (time.perf_counter() - start)


def dataloader_rate(dataset: Any, workers: int, batch_size: int, samples: int) -> float:
    """Samples per second through `torch.utils.data.DataLoader` (shuffled, fixed seed), start-up included.

    Workers start with an empty video-decoder cache: this process has decoded frames already, and
    lerobot's decoders do not survive a fork (see `ved_data.augment.dataset`).
    """
    import torch

    loader = torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=True, num_workers=workers,
        generator=torch.Generator().manual_seed(0), drop_last=False,
        worker_init_fn=_fresh_video_decoders if workers else None,
    )
    seen = 0
    start = time.perf_counter()
    for batch in loader:
        seen += len(batch["index"])
        if seen >= samples:
            break
    return seen / (time.perf_counter() - start)


def _fresh_video_decoders(_worker_id: int) -> None:
    from ved_data.augment.dataset import _fresh_decoders_after_fork

    _fresh_decoders_after_fork()


def rise_rebuild(frame: RawFrame, workspace_min: np.ndarray, workspace_max: np.ndarray, voxel_size: float) -> np.ndarray:
    """One sample as RISE's loader builds it: (M, 6) float32 xyz + rgb of the cropped, voxelized cloud."""
    import open3d as o3d
    from PIL import Image

    colors = np.array(Image.open(frame.color_path).convert("RGB"), dtype=np.uint8)
    depths = np.array(Image.open(frame.depth_path), dtype=np.float32)
    camera = frame.meta.camera
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(colors), o3d.geometry.Image(depths),
        depth_scale=1.0 / frame.meta.depth_scale, depth_trunc=float(np.inf), convert_rgb_to_intensity=False,
    )
    intrinsics = o3d.camera.PinholeCameraIntrinsic(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy)
    cloud = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, intrinsics).voxel_down_sample(voxel_size)
    points = np.asarray(cloud.points, dtype=np.float32)
    rgb = np.asarray(cloud.colors, dtype=np.float32)
    inside = np.all((points >= workspace_min) & (points <= workspace_max), axis=1)
    return np.concatenate([points[inside], rgb[inside]], axis=1)


def rise_rate(raw_frames: list[RawFrame], provenance: dict[str, Any], order: np.ndarray, samples: int) -> float:
    """Samples per second of `rise_rebuild` with the dataset's own crop and voxel size."""
    low = np.asarray(provenance["workspace_crop"]["min"], np.float32)
    high = np.asarray(provenance["workspace_crop"]["max"], np.float32)
    voxel_size = float(provenance["voxel_size"])
    return rate(lambda i: rise_rebuild(raw_frames[i], low, high, voxel_size), order, samples)


def cloud_only_copy(dataset: Any, root: Path, delta_timestamps: dict[str, list[float]]) -> Any:
    """The dataset without its video views (lerobot's `remove_feature`), opened with `delta_timestamps`."""
    from lerobot.datasets.dataset_tools import remove_feature
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo_id = f"{dataset.repo_id}_cloud_only"
    remove_feature(dataset, list(dataset.meta.video_keys), output_dir=root, repo_id=repo_id)
    return LeRobotDataset(repo_id, root=root, delta_timestamps=delta_timestamps)


def loader_vs_rise_rebuild(dataset_root: Path, repo_id: str, raw_frames: list[RawFrame], samples: int = 100, seed: int = 0) -> dict[str, float]:
    """The short form `bench canonical` quotes: 20-step-chunk samples/s through `LeRobotDataset` with the
    fixes (cloud only, and with the RGB view decoded) against RISE's rebuild of the same frames."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    provenance = json.loads((dataset_root / "meta" / "ved_data.json").read_text())
    chunk = {"action": [k / int(provenance["counts"]["fps"]) for k in range(CHUNK_STEPS)]}
    order = np.random.default_rng(seed).permutation(len(raw_frames))
    figures = {"rise_rebuild_samples_per_s": rise_rate(raw_frames, provenance, order, max(10, samples // 5))}
    with lerobot_reading_fixes(), tempfile.TemporaryDirectory() as tmp:
        with_view = LeRobotDataset(repo_id, root=dataset_root, delta_timestamps=chunk)
        cloud_only = cloud_only_copy(with_view, Path(tmp) / "cloud_only", chunk)
        figures["item_chunk_cloud_only_samples_per_s"] = rate(lambda i: cloud_only[i], order, samples)
        figures["item_chunk_samples_per_s"] = rate(lambda i: with_view[i], order, samples)
    figures["ratio_vs_rise_rebuild"] = figures["item_chunk_cloud_only_samples_per_s"] / figures["rise_rebuild_samples_per_s"]
    figures["ratio_vs_rise_rebuild_with_rgb_view"] = figures["item_chunk_samples_per_s"] / figures["rise_rebuild_samples_per_s"]
    return figures


def raw_frames_of_rows(result: api.CanonicalizeResult) -> list[RawFrame]:
    """Raw colour/depth files of every dataset row, in dataset order (the export's own frame order)."""
    frames: list[RawFrame] = []
    for episode in sorted(result.report.episodes, key=lambda e: e.episode):
        ingest, actions_dir = episode.artifact("ingest"), episode.artifact("actions")
        if ingest is None or actions_dir is None:  # the report's entry for the dataset itself
            continue
        table = artifacts.load_table(ingest[0] / artifacts.FRAMES_TABLE)
        actions = artifacts.load_table(actions_dir[0] / artifacts.ACTIONS_TABLE)
        meta = CaptureMeta.model_validate_json((ingest[0] / artifacts.CAPTURE_COPY).read_text())
        kept = np.flatnonzero(actions["kept"])
        for segment in np.unique(actions["segment"][kept]):
            for row in kept[actions["segment"][kept] == segment]:
                frames.append(RawFrame(Path(table["color_path"][row]).resolve(), Path(table["depth_path"][row]).resolve(), meta))
    return frames


def bench_loader(
    dataset_root: Path,
    repo_id: str,
    raw_frames: list[RawFrame],
    samples: int = 200,
    batch_size: int = 8,
    workers: tuple[int, ...] = (0, 2),
    seed: int = 0,
    scratch: Path | None = None,
) -> dict[str, Any]:
    """All figures of `ved-data bench loader` on one exported dataset (see the module docstring)."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    provenance = json.loads((dataset_root / "meta" / "ved_data.json").read_text())
    fps = int(provenance["counts"]["fps"])
    chunk = {"action": [k / fps for k in range(CHUNK_STEPS)]}
    order = np.random.default_rng(seed).permutation(len(raw_frames))
    slow = max(3, samples // 50)  # lerobot's own path reads a chunked sample in about a second
    figures: dict[str, Any] = {
        "frames": len(raw_frames),
        "chunk_steps": CHUNK_STEPS,
        "torch_threads": torch.get_num_threads(),
        "cpu_cores_allowed": len(os.sched_getaffinity(0)),
        "dataset_bytes_per_frame": folder_size(dataset_root) / max(len(raw_frames), 1),
    }

    logger.info("bench loader: RISE's per-sample rebuild on %d frames", len(raw_frames))
    figures["rise_rebuild_samples_per_s"] = rise_rate(raw_frames, provenance, order, max(10, samples // 5))

    logger.info("bench loader: lerobot as installed (%d chunked samples, about a second each)", slow)
    was_installed = is_installed()
    uninstall()  # "before": lerobot's reader exactly as installed
    plain = LeRobotDataset(repo_id, root=dataset_root)
    plain_chunk = LeRobotDataset(repo_id, root=dataset_root, delta_timestamps=chunk)
    figures["before_hf_row_cloud_samples_per_s"] = rate(lambda i: plain.hf_dataset[i]["point_cloud"], order, slow * 4)
    figures["before_item_samples_per_s"] = rate(lambda i: plain[i], order, slow * 4)
    figures["before_item_chunk_samples_per_s"] = rate(lambda i: plain_chunk[i], order, slow)

    with lerobot_reading_fixes() as fixes, tempfile.TemporaryDirectory(dir=scratch) as tmp:
        figures["reading_fixes"] = fixes.to_dict()
        logger.info("bench loader: with ved-data's reading fixes (%s)", fixes.to_dict())
        fast = LeRobotDataset(repo_id, root=dataset_root)
        fast_chunk = LeRobotDataset(repo_id, root=dataset_root, delta_timestamps=chunk)
        cloud_chunk = cloud_only_copy(fast, Path(tmp) / "cloud_only", chunk)
        figures["after_hf_row_cloud_samples_per_s"] = rate(lambda i: fast.hf_dataset[i]["point_cloud"], order, samples)
        figures["after_item_samples_per_s"] = rate(lambda i: fast[i], order, samples)
        figures["after_item_chunk_samples_per_s"] = rate(lambda i: fast_chunk[i], order, samples)
        figures["after_item_chunk_cloud_only_samples_per_s"] = rate(lambda i: cloud_chunk[i], order, samples)
        for n in workers:
            logger.info("bench loader: DataLoader, %d workers", n)
            figures[f"dataloader_{n}_workers_samples_per_s"] = dataloader_rate(fast_chunk, n, batch_size, samples)
            figures[f"dataloader_{n}_workers_cloud_only_samples_per_s"] = dataloader_rate(cloud_chunk, n, batch_size, samples)

    if was_installed:
        install()
    rise = figures["rise_rebuild_samples_per_s"]
    figures["ratio_vs_rise_rebuild"] = figures["after_item_chunk_cloud_only_samples_per_s"] / rise
    figures["ratio_vs_rise_rebuild_with_rgb_view"] = figures["after_item_chunk_samples_per_s"] / rise
    figures["before_ratio_vs_rise_rebuild"] = figures["before_item_chunk_samples_per_s"] / rise
    return figures


def bench_loader_cli(raw_root: Path, workspace: Path | None, samples: int, batch_size: int) -> dict[str, Any]:
    """Export the raw root (or re-use `workspace`'s cached export), then `bench_loader` on it."""
    with tempfile.TemporaryDirectory() as tmp:
        ws = workspace or Path(tmp) / "ws"
        api.ingest(raw_root.resolve(), TASK, ws)
        result = api.canonicalize(ws, RunOptions())
        frames = raw_frames_of_rows(result)
        return bench_loader(result.dataset_path, result.summary["repo_id"], frames, samples, batch_size, scratch=Path(tmp))
