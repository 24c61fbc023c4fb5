"""A real client trains on the export, and lerobot's own dataset edits work on it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ved_data.export.cloud_stats import cloud_feature_stats
from ved_data.export.lerobot_features import LABEL_CER, LABEL_PADDING, LABEL_SCENE, pack_cloud, unpack_cloud


def test_pack_cloud_keeps_every_cer_point_and_is_deterministic() -> None:
    rng = np.random.default_rng(0)
    points = rng.normal(size=(500, 6)).astype(np.float32)
    labels = np.full(500, LABEL_SCENE, np.uint8)
    labels[-40:] = LABEL_CER
    flat, packed, subsampled = pack_cloud(points, labels, 100, seed=7)
    assert subsampled and flat.shape == (600,) and packed.shape == (100,)
    assert (packed == LABEL_CER).sum() == 40 and (packed == LABEL_SCENE).sum() == 60
    again, _, _ = pack_cloud(points, labels, 100, seed=7)
    assert np.array_equal(flat, again)
    kept, kept_labels = unpack_cloud(flat, packed)
    cer_rows = {tuple(r) for r in points[labels == LABEL_CER]}
    assert {tuple(r) for r in kept[kept_labels == LABEL_CER]} == cer_rows


def test_pack_cloud_pads_small_clouds() -> None:
    points = np.ones((10, 6), np.float32)
    flat, packed, subsampled = pack_cloud(points, np.full(10, LABEL_SCENE, np.uint8), 32, seed=0)
    assert not subsampled and (packed == LABEL_PADDING).sum() == 22 and np.all(flat.reshape(32, 6)[10:] == 0)


def test_cloud_stats_are_per_channel_over_real_points() -> None:
    points = np.zeros((2, 4, 6), np.float32)
    points[:, :3] = np.arange(6, dtype=np.float32)  # 3 real points per frame, one padding slot
    labels = np.array([[1, 1, 2, 0], [1, 1, 2, 0]], np.uint8)
    stats = cloud_feature_stats(points.reshape(2, -1), labels)
    assert stats["point_cloud"]["mean"].shape == (6,)
    assert np.allclose(stats["point_cloud"]["mean"], np.arange(6)) and stats["point_cloud"]["count"][0] == 6


def _dataset(example_build: dict) -> tuple[str, Path]:
    result = example_build["result"]
    return result.summary["repo_id"], result.dataset_path


def test_lerobot_train_act_runs_on_the_export(example_build: dict, tmp_path: Path) -> None:
    """lerobot-train ACT with 20-step action chunks, reading through ved-data's fixes (loaded with
    lerobot's own plugin flag, as docs/datasets.md tells users to)."""
    repo_id, root = _dataset(example_build)
    command = [
        str(Path(sys.executable).with_name("lerobot-train")),
        "--dataset.discover_packages_path=ved_data.export.lerobot_plugin",
        f"--dataset.repo_id={repo_id}", f"--dataset.root={root}",
        "--policy.type=act", "--policy.chunk_size=20", "--policy.n_action_steps=20", "--policy.device=cpu", "--policy.pretrained_backbone_weights=null",
        "--policy.push_to_hub=false", "--steps=2", "--batch_size=2", "--num_workers=0",
        "--save_checkpoint=false", "--wandb.enable=false", f"--output_dir={tmp_path / 'train'}",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "End of training" in done.stdout + done.stderr


def test_lerobot_delete_split_and_merge_work_on_the_export(example_build: dict, tmp_path: Path) -> None:
    from lerobot.datasets.dataset_tools import delete_episodes, merge_datasets, split_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    repo_id, root = _dataset(example_build)
    dataset = LeRobotDataset(repo_id, root=root)
    assert dataset.num_episodes >= 2
    first_len = dataset.meta.episodes["length"][0]
    smaller = delete_episodes(dataset, [0], output_dir=tmp_path / "deleted", repo_id=f"{repo_id}_deleted")
    assert smaller.num_episodes == dataset.num_episodes - 1 and len(smaller) == len(dataset) - first_len
    item = smaller[0]
    assert item["point_cloud"].shape == dataset[0]["point_cloud"].shape
    splits = split_dataset(dataset, {"train": [0], "val": list(range(1, dataset.num_episodes))}, output_dir=tmp_path / "split")
    assert splits["train"].num_episodes == 1 and splits["val"].num_episodes == dataset.num_episodes - 1
    assert len(splits["train"]) + len(splits["val"]) == len(dataset)
    merged = merge_datasets([splits["train"], splits["val"]], output_repo_id=f"{repo_id}_merged", output_dir=tmp_path / "merged")
    assert merged.num_episodes == dataset.num_episodes and len(merged) == len(dataset)
    assert np.array_equal(merged[len(merged) - 1]["point_cloud"].numpy(), dataset[len(dataset) - 1]["point_cloud"].numpy())


def test_lerobot_tools_output_reads_through_the_fixes(example_build: dict, tmp_path: Path) -> None:
    """A dataset lerobot's tools wrote (here: episode 0 deleted) reads the same with ved-data's fixes."""
    from lerobot.datasets.dataset_tools import delete_episodes
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from ved_data.export import lerobot_reading

    repo_id, root = _dataset(example_build)
    lerobot_reading.uninstall()
    smaller = delete_episodes(LeRobotDataset(repo_id, root=root), [0], output_dir=tmp_path / "deleted", repo_id=f"{repo_id}_d")
    chunk = {"action": [k / smaller.fps for k in range(20)]}
    stock = LeRobotDataset(f"{repo_id}_d", root=tmp_path / "deleted", delta_timestamps=chunk)
    with lerobot_reading.lerobot_reading_fixes():
        fast = LeRobotDataset(f"{repo_id}_d", root=tmp_path / "deleted", delta_timestamps=chunk)
        assert fast.hf_dataset.format["type"] == lerobot_reading.FORMAT_TYPE
        for row in (0, len(fast) - 1):
            a, b = stock[row], fast[row]
            for key in ("point_cloud", "point_cloud_label", "action", "action_is_pad", "index", "episode_index"):
                assert torch.equal(a[key], b[key]), key
