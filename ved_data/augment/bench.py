"""How long the augmentation itself takes per sample (what `ved-data bench augment` reports).

Decoding (parquet rows, video frames) is done once up front and excluded: the figure is the
transform's own cost on a recovery-eligible sample with p = 1, i.e. the worst case a training
loop pays (perturbation draws, recovery, CER, workspace and collision checks, packing).
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from pathlib import Path

import numpy as np

from ved_data.augment.config import AugmentConfig, AugmentError, chunk_delta_timestamps, load_dataset_geometry
from ved_data.augment.dataset import sample_rng
from ved_data.augment.transform import ConfigDecorrelationAugment

logger = logging.getLogger(__name__)

DEFAULT_BENCH_SAMPLES = 200
MAX_DECODED_ITEMS = 32  # distinct eligible frames decoded for the bench (cycled through)


def bench_augment(
    dataset_root: Path | str,
    repo_id: str,
    n_samples: int = DEFAULT_BENCH_SAMPLES,
    seed: int = 0,
    config: AugmentConfig | None = None,
) -> dict:
    """Median time of the augmentation transform per sample, milliseconds, and what it did.

    Returns:
        {"ms_per_sample" (median), "ms_p95", "ms_mean", "n_samples", "distinct_frames",
         "outcomes" {augmented, gave_up}, "rejections" {reason: count}, "tries_per_sample"}.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    from ved_data.export.lerobot_reading import install

    install()  # the same reading path as training (20-step chunks without converting 20 clouds)

    root = Path(dataset_root)
    config = (config or AugmentConfig()).model_copy(update={"p": 1.0})
    fps = LeRobotDatasetMetadata(repo_id, root=root).fps
    base = LeRobotDataset(repo_id, root=root, delta_timestamps=chunk_delta_timestamps(fps, config.chunk_size))
    eligible = np.flatnonzero(np.asarray(base.hf_dataset.with_format("numpy")["recovery_eligible"]).reshape(-1))
    if len(eligible) == 0:
        raise AugmentError(f"{root}: no recovery-eligible frame to benchmark")
    picked = eligible[np.linspace(0, len(eligible) - 1, min(len(eligible), MAX_DECODED_ITEMS)).round().astype(int)]
    items = [base[int(i)] for i in np.unique(picked)]
    augment = ConfigDecorrelationAugment(load_dataset_geometry(root), config)
    times, outcomes = [], Counter()
    for n in range(n_samples):
        item = items[n % len(items)]
        rng = sample_rng(seed, 0, n)
        start = time.perf_counter()
        _, outcome = augment(item, rng)
        times.append((time.perf_counter() - start) * 1e3)
        outcomes[outcome.value] += 1
    times_array = np.asarray(times)
    rejected = sum(augment.rejections.values())
    accepted = outcomes.get("augmented", 0)
    result = {
        "ms_per_sample": float(np.median(times_array)),
        "ms_p95": float(np.percentile(times_array, 95)),
        "ms_mean": float(times_array.mean()),
        "n_samples": n_samples,
        "distinct_frames": len(items),
        "outcomes": dict(outcomes),
        "rejections": dict(augment.rejections),
        "tries_per_sample": float((rejected + accepted) / n_samples),
    }
    logger.info("augment bench: %.3f ms/sample (median over %d)", result["ms_per_sample"], n_samples)
    return result
