"""ved-data's lerobot reading fixes: the same tensors as lerobot's own reader, equal to what the export wrote."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ved_data import artifacts
from ved_data.export import lerobot_reading
from ved_data.export.lerobot_features import pack_cloud

CHUNK = 20


@pytest.fixture
def fresh_fixes():
    """Each test starts and ends with lerobot's reader as installed."""
    lerobot_reading.uninstall()
    yield
    lerobot_reading.uninstall()


def _dataset(example_build: dict, **kwargs):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    result = example_build["result"]
    return LeRobotDataset(result.summary["repo_id"], root=result.dataset_path, **kwargs)


def _chunk(fps: int) -> dict[str, list[float]]:
    return {"action": [k / fps for k in range(CHUNK)]}


def _assert_same_item(expected: dict, actual: dict) -> None:
    assert expected.keys() == actual.keys()
    for key, value in expected.items():
        if isinstance(value, torch.Tensor):
            got = actual[key]
            assert got.dtype == value.dtype and got.shape == value.shape, key
            assert torch.equal(got, value), key
        else:
            assert actual[key] == value, key


def _written_rows(result) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(flat cloud, labels, action) of every dataset row, rebuilt from the stage artifacts the export read."""
    rows = []
    for episode in sorted(result.report.episodes, key=lambda e: e.episode):
        if episode.artifact("canonical") is None:  # the report's entry for the dataset itself
            continue
        actions = artifacts.load_table(episode.artifact("actions")[0] / artifacts.ACTIONS_TABLE)
        clouds = artifacts.CloudSequence(episode.artifact("canonical")[0] / artifacts.CLOUDS_FILE)
        kept = np.flatnonzero(actions["kept"])
        cloud_of_row = {int(row): i for i, row in enumerate(kept)}
        for segment in np.unique(actions["segment"][kept]):
            for row in kept[actions["segment"][kept] == segment]:
                points, labels = clouds[cloud_of_row[int(row)]]
                flat, packed, _ = pack_cloud(points, labels, result.summary["num_points"], seed=len(rows))
                rows.append((flat, packed, actions["action_cam"][row].astype(np.float32)))
    return rows


def test_fixed_reads_equal_lerobot_and_what_the_export_wrote(example_build: dict, fresh_fixes) -> None:
    result = example_build["result"]
    fps = result.summary["fps"]
    stock = _dataset(example_build, delta_timestamps=_chunk(fps))
    written = _written_rows(result)
    with lerobot_reading.lerobot_reading_fixes() as fixes:
        assert fixes.delta_queries.startswith("backported") and fixes.zero_copy_rows == "installed"
        fast = _dataset(example_build, delta_timestamps=_chunk(fps))
        assert fast.hf_dataset.format["type"] == lerobot_reading.FORMAT_TYPE
        assert len(fast) == len(written)
        episodes = fast.meta.episodes
        ends = [int(e) for e in episodes["dataset_to_index"]]
        # first and last frames of every episode (the chunk runs past the end there) and a few inside
        rows = sorted({0, 5, *ends, *[e - 1 for e in ends], *[e - CHUNK // 2 for e in ends]} & set(range(len(fast))))
        for row in rows:
            item = fast[row]
            _assert_same_item(stock[row], item)
            flat, labels, _ = written[row]
            assert torch.equal(item["point_cloud"], torch.from_numpy(flat))
            assert torch.equal(item["point_cloud_label"], torch.from_numpy(labels.astype(np.int64)))
            end = next(e for e in ends if e > row)
            steps = np.arange(row, row + CHUNK)
            expected_actions = np.stack([written[min(s, end - 1)][2] for s in steps])
            assert torch.equal(item["action"], torch.from_numpy(expected_actions))
            assert torch.equal(item["action_is_pad"], torch.from_numpy(steps >= end))
        assert any(fast[end - 1]["action_is_pad"].any() for end in ends)


def test_formatter_gives_lerobots_tensors_for_every_numeric_column(fresh_fixes) -> None:
    import datasets
    from lerobot.datasets.io_utils import hf_transform_to_torch

    rng = np.random.default_rng(0)
    n = 7
    columns = {
        "f32": rng.normal(size=n).astype(np.float32),
        "f64": rng.normal(size=n),
        "i16": rng.integers(-300, 300, n).astype(np.int16),
        "u8": rng.integers(0, 255, n).astype(np.uint8),
        "flag": rng.random(n) > 0.5,
        "vec": rng.normal(size=(n, 5)).astype(np.float32),
        "labels": rng.integers(0, 3, (n, 4)).astype(np.uint8),
        "mask": rng.random((n, 3)) > 0.5,
    }
    features = datasets.Features({
        "f32": datasets.Value("float32"), "f64": datasets.Value("float64"), "i16": datasets.Value("int16"),
        "u8": datasets.Value("uint8"), "flag": datasets.Value("bool"),
        "vec": datasets.Sequence(datasets.Value("float32"), length=5),
        "labels": datasets.Sequence(datasets.Value("uint8"), length=4),
        "mask": datasets.Sequence(datasets.Value("bool"), length=3),
    })
    stock = datasets.Dataset.from_dict({k: v.tolist() for k, v in columns.items()}, features=features)
    stock.set_transform(hf_transform_to_torch)
    assert lerobot_reading.converts_like_lerobot(stock)
    lerobot_reading.install()
    fast = stock.with_format(lerobot_reading.FORMAT_TYPE)
    _assert_same_item(stock[3], fast[3])
    for query in ([6, 0, 6, 2], slice(1, 5)):
        expected, actual = stock[query], fast[query]
        assert expected.keys() == actual.keys()
        for key in expected:
            assert len(expected[key]) == len(actual[key])
            for e, a in zip(expected[key], actual[key]):
                assert e.dtype == a.dtype and e.shape == a.shape and torch.equal(e, a), key
    for e, a in zip(stock.select_columns("vec")[[4, 1]]["vec"], fast.select_columns("vec")[[4, 1]]["vec"]):
        assert torch.equal(e, a)


def test_other_datasets_keep_lerobots_transform(fresh_fixes) -> None:
    import datasets
    from lerobot.datasets.io_utils import hf_transform_to_torch

    numeric = datasets.Dataset.from_dict({"x": [1.0, 2.0]})
    numeric.set_transform(lambda batch: batch)  # not lerobot's transform
    assert not lerobot_reading.converts_like_lerobot(numeric)
    for values in ({"name": ["a", "b"]}, {"ragged": [[1.0], [2.0, 3.0]]}):
        other = datasets.Dataset.from_dict(values)
        other.set_transform(hf_transform_to_torch)
        assert not lerobot_reading.converts_like_lerobot(other)


def test_delta_fix_steps_aside_when_lerobot_has_it(fresh_fixes, monkeypatch: pytest.MonkeyPatch) -> None:
    from lerobot.datasets.dataset_reader import DatasetReader

    own_query = DatasetReader._query_hf_dataset
    monkeypatch.setattr(DatasetReader, "_column_view", lambda self, key: None, raising=False)
    fixes = lerobot_reading.install()
    assert fixes.delta_queries == "upstream"
    assert DatasetReader._query_hf_dataset is own_query
    lerobot_reading.uninstall()
    monkeypatch.delattr(DatasetReader, "_column_view")
    monkeypatch.setattr(DatasetReader, "_query_hf_dataset", lambda self, per_item: {})
    fixes = lerobot_reading.install()
    assert fixes.delta_queries.startswith("left alone")


def test_spawned_dataloader_workers_read_through_the_fixes(example_build: dict, fresh_fixes) -> None:
    fps = example_build["result"].summary["fps"]
    with lerobot_reading.lerobot_reading_fixes():
        fast = _dataset(example_build, delta_timestamps=_chunk(fps))
        indices = [0, len(fast) - 1]
        subset = torch.utils.data.Subset(fast, indices)
        loader = torch.utils.data.DataLoader(subset, batch_size=2, num_workers=1, multiprocessing_context="spawn")
        batch = next(iter(loader))
        for position, row in enumerate(indices):
            item = fast[row]
            assert torch.equal(batch["point_cloud"][position], item["point_cloud"])
            assert torch.equal(batch["action"][position], item["action"])
            assert torch.equal(batch["action_is_pad"][position], item["action_is_pad"])


def test_bench_loader_reports_every_figure_on_the_same_frames(example_build: dict, fresh_fixes, tmp_path) -> None:
    """The benchmark runs end to end (figures are read from its output, not asserted as speeds here)."""
    from ved_data.bench.loader import bench_loader, raw_frames_of_rows

    result = example_build["result"]
    frames = raw_frames_of_rows(result)
    assert len(frames) == result.summary["frames"] and all(f.color_path.is_file() and f.depth_path.is_file() for f in frames)
    figures = bench_loader(result.dataset_path, result.summary["repo_id"], frames, samples=8, scratch=tmp_path)
    assert figures["reading_fixes"]["zero_copy_rows"] == "installed"
    rates = [key for key in figures if key.endswith("_samples_per_s")]
    assert {"rise_rebuild_samples_per_s", "before_item_chunk_samples_per_s", "after_item_chunk_cloud_only_samples_per_s",
            "dataloader_0_workers_samples_per_s", "dataloader_2_workers_cloud_only_samples_per_s"} <= set(rates)
    assert all(figures[key] > 0 for key in rates)
    assert figures["ratio_vs_rise_rebuild"] == figures["after_item_chunk_cloud_only_samples_per_s"] / figures["rise_rebuild_samples_per_s"]
    assert not lerobot_reading.is_installed()  # the benchmark leaves the process as it found it
