"""Per-channel statistics for the flattened point-cloud features, instead of lerobot's per-element ones.

lerobot computes min/max/mean/std/quantiles for every element of every numeric feature. For a
flattened N×6 cloud that is ~100k meaningless "dimensions" (element k is whatever point happened
to land in slot k/6): measured on the example, 37 s of a 63 s export and a 31 MB `stats.json`.
What a point-cloud policy needs to normalise is per channel (x, y, z, r, g, b) over real points.

So while ved-data saves an episode, lerobot's `compute_episode_stats` is wrapped: every other
feature gets lerobot's own statistics unchanged; `point_cloud` gets lerobot's running statistics
(`get_feature_stats` is one update of them) over the (M, 6) valid points (padding excluded), shape
(6,); `point_cloud_label` over all labels, shape (1,). The export feeds them chunk by chunk
(`CloudStats`, from `ved_data.export.episode_writer`), so an episode's clouds need not fit in memory. The shapes are the same in every episode, so lerobot's aggregation, episode deletion,
split and merge work on them (tested in tests/test_export.py).
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Callable, Iterator

import numpy as np

from ved_data.export.lerobot_features import LABEL_PADDING, POINT_CHANNELS

CLOUD_KEY = "point_cloud"
LABEL_KEY = "point_cloud_label"


class CloudStats:
    """Per-channel stats of clouds fed in chunks of frames, with lerobot's running statistics.

    lerobot's `get_feature_stats` is one `RunningQuantileStats.update` over the whole array; here
    each chunk is one update, so one chunk gives exactly lerobot's figures and several give
    lerobot's own streaming estimate (exact min/max/mean/std, histogram quantiles), as its
    streaming video encoder computes them for images. Memory holds one chunk, not the episode.
    """

    def __init__(self) -> None:
        from lerobot.datasets.compute_stats import RunningQuantileStats

        self._points, self._labels = RunningQuantileStats(), RunningQuantileStats()
        self._few_points = np.zeros((0, POINT_CHANNELS), dtype=np.float32)  # kept while fewer than two
        self._few_labels = np.zeros((0, 1), dtype=np.float32)

    def update(self, points_flat: np.ndarray, labels: np.ndarray) -> None:
        """Add (T, N*6) clouds and their (T, N) labels."""
        points = np.asarray(points_flat, dtype=np.float32).reshape(-1, POINT_CHANNELS)
        flat_labels = np.asarray(labels).reshape(-1)
        valid = points[flat_labels != LABEL_PADDING]
        if len(valid):
            self._points.update(valid)
            if self._points._count < 2:
                self._few_points = np.concatenate([self._few_points, valid])
        if len(flat_labels):
            self._labels.update(flat_labels.astype(np.float32)[:, None])
            if self._labels._count < 2:
                self._few_labels = np.concatenate([self._few_labels, flat_labels.astype(np.float32)[:, None]])

    @staticmethod
    def _statistics(running, fallback: np.ndarray) -> dict[str, np.ndarray]:
        from lerobot.datasets.compute_stats import get_feature_stats

        if running._count < 2:  # lerobot's basic stats for fewer than two samples
            return get_feature_stats(fallback, axis=0, keepdims=False)
        stats = running.get_statistics()
        stats["count"] = np.array([running._count])
        return stats

    def result(self) -> dict[str, dict[str, np.ndarray]]:
        points = self._few_points if len(self._few_points) else np.zeros((1, POINT_CHANNELS), dtype=np.float32)
        labels = self._few_labels if len(self._few_labels) else np.zeros((1, 1), dtype=np.float32)
        return {CLOUD_KEY: self._statistics(self._points, points), LABEL_KEY: self._statistics(self._labels, labels)}


def cloud_feature_stats(points_flat: np.ndarray, labels: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
    """Per-channel stats of (T, N*6) clouds over their non-padding points, and of their (T, N) labels."""
    stats = CloudStats()
    stats.update(points_flat, labels)
    return stats.result()


@contextmanager
def cloud_stats_override(cloud_stats_of: Callable[[dict], dict | None]) -> Iterator[None]:
    """Within the block, lerobot's episode statistics take the cloud features' statistics from
    `cloud_stats_of(episode_data)` (None: lerobot's own for that episode) and compute every other
    feature as usual. The one place where ved-data wraps lerobot's `compute_episode_stats`."""
    from lerobot.datasets import dataset_writer

    original = dataset_writer.compute_episode_stats
    cloud_keys = (CLOUD_KEY, LABEL_KEY)

    def compute_episode_stats(episode_data: dict, features: dict, *args, **kwargs) -> dict:
        cloud_stats = cloud_stats_of(episode_data)
        if cloud_stats is None:
            return original(episode_data, features, *args, **kwargs)
        rest = {k: v for k, v in episode_data.items() if k not in cloud_keys}
        rest_features = {k: v for k, v in features.items() if k not in cloud_keys}
        stats = original(rest, rest_features, *args, **kwargs)
        stats.update(cloud_stats)
        return stats

    dataset_writer.compute_episode_stats = compute_episode_stats
    try:
        yield
    finally:
        dataset_writer.compute_episode_stats = original


def per_channel_cloud_stats():
    """Within the block, lerobot's episode statistics treat in-memory cloud features per channel."""

    def from_episode(episode_data: dict) -> dict | None:
        if CLOUD_KEY not in episode_data or LABEL_KEY not in episode_data:
            return None
        return cloud_feature_stats(np.asarray(episode_data[CLOUD_KEY]), np.asarray(episode_data[LABEL_KEY]))

    return cloud_stats_override(from_episode)
