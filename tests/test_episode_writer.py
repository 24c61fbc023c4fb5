"""ved-data's bounded lerobot writer: the same dataset as lerobot's own writer, read back by lerobot,
with every video frame kept, and memory that does not grow with the episode."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from ved_data.export.cloud_stats import CloudStats, cloud_feature_stats, per_channel_cloud_stats
from ved_data.export.episode_writer import create_bounded_dataset
from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE, dataset_features, pack_cloud

NUM_POINTS = 64
HEIGHT, WIDTH = 48, 64
TASK = "stack the cups"
EPISODE_LENGTHS = (11, 3, 1)  # 11 frames = 3 row groups of 4; a 1-frame episode has no video statistics from lerobot


def _frames(length: int, seed: int) -> list[dict]:
    """Frames with distinct flat colours (so a dropped or reordered video frame shows) and varied clouds."""
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(length):
        size = int(rng.integers(10, NUM_POINTS + 20))  # some clouds padded, some subsampled
        points = rng.normal(size=(size, 6)).astype(np.float32)
        labels = np.full(size, LABEL_SCENE, np.uint8)
        labels[:5] = LABEL_CER
        flat, packed, _ = pack_cloud(points, labels, NUM_POINTS, seed=seed * 100 + k)
        image = np.empty((HEIGHT, WIDTH, 3), np.uint8)
        image[:] = (20 * k + 10 * seed) % 256, (255 - 20 * k) % 256, 128
        state = rng.normal(size=10).astype(np.float32)
        frames.append({
            "observation.images.cam": image,
            "action": rng.normal(size=10).astype(np.float32),
            "point_cloud": flat,
            "point_cloud_label": packed,
            "cer.pose": state[:9],
            "cer.width": state[9:10],
            "phase": np.asarray([k % 5], dtype=np.int64),
            "recovery_eligible": np.asarray([bool(k % 2)]),
            "observation.state": state,
            "task": TASK,
        })
    return frames


def _write(root: Path, episodes: list[list[dict]], bounded: bool) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = dataset_features(NUM_POINTS, (HEIGHT, WIDTH, 3), "cam", with_state=True)
    if bounded:
        dataset = create_bounded_dataset("test/bounded", 10, features, root, rows_per_group=4)
        for frames in episodes:
            for frame in frames:
                dataset.add_frame(dict(frame))
            dataset.save_episode()
        dataset.finalize()
    else:  # lerobot's own writer, as the export used it before
        dataset = LeRobotDataset.create(repo_id="test/plain", fps=10, features=features, root=root, use_videos=True)
        with per_channel_cloud_stats():
            for frames in episodes:
                for frame in frames:
                    dataset.add_frame(dict(frame))
                dataset.save_episode()
        dataset.finalize()


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict:
    episodes = [_frames(length, seed) for seed, length in enumerate(EPISODE_LENGTHS)]
    root = tmp_path_factory.mktemp("writer")
    _write(root / "bounded", episodes, bounded=True)
    _write(root / "plain", episodes, bounded=False)
    return {"episodes": episodes, "bounded": root / "bounded", "plain": root / "plain"}


def _open(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from ved_data.export.lerobot_reading import install

    install()
    return LeRobotDataset("test/read", root=root)


def test_the_data_table_is_lerobots_own(written: dict) -> None:
    """Every non-video column, as lerobot reads it, equals what lerobot's own writer wrote."""
    bounded, plain = _open(written["bounded"]), _open(written["plain"])
    assert bounded.num_episodes == plain.num_episodes == len(EPISODE_LENGTHS)
    ours = bounded.hf_dataset.with_format("arrow")[:]
    theirs = plain.hf_dataset.with_format("arrow")[:]
    assert ours.column_names == theirs.column_names
    for name in theirs.column_names:
        assert ours.column(name).equals(theirs.column(name)), name
    assert list(bounded.meta.episodes["length"]) == list(EPISODE_LENGTHS)
    import pyarrow.parquet as pq

    data = pq.ParquetFile(next((written["bounded"] / "data").rglob("*.parquet")))
    assert data.metadata.num_row_groups == 3 + 1 + 1  # row groups of 4 frames


def test_every_video_frame_is_kept_in_order(written: dict) -> None:
    dataset = _open(written["bounded"])
    row = 0
    for frames in written["episodes"]:
        colours = np.array([f["observation.images.cam"][0, 0] for f in frames], dtype=float)
        for k in range(len(frames)):
            decoded = (dataset[row]["observation.images.cam"].permute(1, 2, 0).numpy() * 255).mean(axis=(0, 1))
            assert np.argmin(np.abs(colours - decoded).sum(axis=1)) == k
            row += 1


def test_statistics_match_lerobots(written: dict) -> None:
    bounded, plain = _open(written["bounded"]).meta.stats, _open(written["plain"]).meta.stats
    for key in ("action", "cer.pose", "phase", "observation.state", "index"):
        for stat in ("min", "max", "mean", "std", "count"):
            assert np.allclose(bounded[key][stat], plain[key][stat]), (key, stat)
    for key in ("point_cloud", "point_cloud_label"):  # exact moments; quantiles from chunked histograms
        for stat in ("min", "max", "mean", "std", "count"):
            assert np.allclose(bounded[key][stat], plain[key][stat], atol=1e-5), (key, stat)
        assert np.allclose(bounded[key]["q50"], plain[key]["q50"], atol=0.05)
    image = "observation.images.cam"
    assert bounded[image]["count"][0] == plain[image]["count"][0] == sum(EPISODE_LENGTHS)  # frames, not pixels
    assert np.allclose(bounded[image]["mean"], plain[image]["mean"], atol=0.02)


def test_chunked_cloud_stats_equal_one_pass_moments() -> None:
    rng = np.random.default_rng(3)
    clouds = rng.normal(size=(9, NUM_POINTS * 6)).astype(np.float32)
    labels = rng.integers(0, 3, size=(9, NUM_POINTS)).astype(np.uint8)
    whole = cloud_feature_stats(clouds, labels)
    chunked = CloudStats()
    for start in range(0, 9, 4):
        chunked.update(clouds[start:start + 4], labels[start:start + 4])
    parts = chunked.result()
    for key in whole:
        for stat in ("min", "max", "mean", "std", "count"):
            assert np.allclose(parts[key][stat], whole[key][stat], atol=1e-5), (key, stat)


def test_memory_does_not_grow_with_the_episode(tmp_path: Path) -> None:
    """Python-allocated memory while adding frames: 60 frames more cost (far) less than their clouds."""
    features = dataset_features(4096, (HEIGHT, WIDTH, 3), "cam", with_state=True)
    dataset = create_bounded_dataset("test/memory", 10, features, tmp_path / "ds", rows_per_group=8)
    template = _frames(1, 0)[0]
    flat, packed, _ = pack_cloud(np.ones((5000, 6), np.float32), np.full(5000, LABEL_SCENE, np.uint8), 4096, seed=0)
    template.update({"point_cloud": flat, "point_cloud_label": packed})
    tracemalloc.start()
    try:
        for _ in range(10):
            dataset.add_frame(dict(template))
        after_10, _ = tracemalloc.get_traced_memory()
        for _ in range(60):
            dataset.add_frame(dict(template))
        after_70, _ = tracemalloc.get_traced_memory()
        dataset.save_episode()
    finally:
        tracemalloc.stop()
    dataset.finalize()
    clouds_of_60_frames = 60 * (flat.nbytes + packed.nbytes)  # 6.1 MB
    assert after_70 - after_10 < clouds_of_60_frames / 10
    assert _open(tmp_path / "ds").num_frames == 70
