"""On-the-fly augmentation as a PyTorch dataset wrapped around a ved-data `LeRobotDataset`.

Reproducibility: each sample's generator is `np.random.default_rng(SeedSequence([seed, epoch,
index]))`. It depends on the base seed, the epoch and the sample index only — not on which
DataLoader worker happens to load the sample — so a seeded run gives the same batches with any
number of workers (a worker-id-derived stream would change whenever `num_workers` does), and
`set_epoch` draws fresh perturbations every epoch ("repeated resampling", paper). Call
`set_epoch` before iterating a DataLoader with `persistent_workers=False` (the default): workers
are forked from the main process's copy each epoch.

Workers and video: lerobot keeps opened video decoders in a process-wide cache, and a decoder
opened in the main process and inherited by a forked worker fails ("Invalid data found when
processing input"). So the first sample a forked worker reads gives that worker a fresh, empty
decoder cache (`_fresh_decoders_after_fork`); the main process's decoders are left alone.

Counters (`outcomes`, and the transform's `rejections`) are per process: with workers, each
worker counts its own samples; read them with `num_workers=0` or from `bench_augment`.
"""

from __future__ import annotations

import logging
import os
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ved_data.augment.config import AugmentConfig, AugmentError, chunk_delta_timestamps, load_dataset_geometry
from ved_data.augment.transform import AugmentOutcome, ConfigDecorrelationAugment

logger = logging.getLogger(__name__)


def sample_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    """The generator of one sample: a pure function of (base seed, epoch, sample index)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(epoch), int(index)]))


class AugmentedDataset(torch.utils.data.Dataset):
    """`base[i]` with configuration-decorrelation augmentation applied (see `ConfigDecorrelationAugment`).

    Args:
        base: a `LeRobotDataset` exported by ved-data, loaded with an action chunk
            (`delta_timestamps={"action": [i / fps for i in range(20)]}`).
        augment: the transform (built from the dataset's `meta/ved_data.json`).
        seed: base seed of every sample's generator.
    """

    def __init__(self, base: Any, augment: ConfigDecorrelationAugment, seed: int = 0) -> None:
        delta = getattr(base, "delta_timestamps", None) or {}
        if "action" not in delta:
            raise AugmentError("the dataset must be loaded with an action chunk: delta_timestamps={'action': [...]}")
        self.base = base
        self.augment = augment
        self.seed = int(seed)
        self.epoch = 0
        self.outcomes: Counter[str] = Counter()
        self._pid = os.getpid()

    def set_epoch(self, epoch: int) -> None:
        """Draw different perturbations in a new epoch (same ones again for the same epoch)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, index: int) -> dict[str, Any]:
        if os.getpid() != self._pid:
            _fresh_decoders_after_fork()
            self._pid = os.getpid()
        item = self.base[index]
        augmented, outcome = self.augment(item, sample_rng(self.seed, self.epoch, index))
        self.outcomes[outcome.value] += 1
        return augmented


def _fresh_decoders_after_fork() -> None:
    """Give this (forked) process its own empty lerobot video-decoder cache."""
    from lerobot.datasets import video_utils

    video_utils._default_decoder_cache = video_utils.VideoDecoderCache()


def open_augmented_dataset(
    dataset_root: Path | str,
    repo_id: str,
    config: AugmentConfig | None = None,
    seed: int = 0,
    **lerobot_kwargs: Any,
) -> AugmentedDataset:
    """Load a ved-data dataset with the config's action chunk and wrap it for augmentation.

    Installs ved-data's lerobot reading fixes first (`ved_data.export.lerobot_reading`): without them
    lerobot 0.6 converts the 20 clouds of every action chunk through Python objects.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    from ved_data.export.lerobot_reading import install

    install()

    config = config or AugmentConfig()
    root = Path(dataset_root)
    fps = LeRobotDatasetMetadata(repo_id, root=root).fps
    base = LeRobotDataset(repo_id, root=root, delta_timestamps=chunk_delta_timestamps(fps, config.chunk_size), **lerobot_kwargs)
    return AugmentedDataset(base, ConfigDecorrelationAugment(load_dataset_geometry(root), config), seed=seed)


__all__ = ["AugmentOutcome", "AugmentedDataset", "open_augmented_dataset", "sample_rng"]
