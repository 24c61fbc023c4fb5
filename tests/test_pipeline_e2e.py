"""The whole pipeline on the bundled example: real MediaPipe, real depth, a real LeRobot dataset.

One workspace is built per session (`example_build` in conftest: ingest + canonicalize of
examples/raw), then each test
checks one promise: the dataset loads with LeRobot and yields 20-step action chunks, frame counts
match the valid frames, re-runs are cached, and a changed voxel size re-runs only what it must.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import EXAMPLE_RAW, tree_fingerprint
from ved_data import api, artifacts
from ved_data.capture import discover_episodes
from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE, unpack_cloud
from ved_data.stages.base import RunOptions


def _kept_frames(report) -> dict[str, int]:
    """Frames the actions stage kept (tracked span) per episode, read from its artifacts."""
    return {
        e.episode: int(artifacts.load_table(e.artifact("actions")[0] / artifacts.ACTIONS_TABLE)["kept"].sum())
        for e in report.episodes
        if e.artifact("actions") is not None
    }


def test_first_run_runs_every_stage_once_per_episode(example_build: dict) -> None:
    episodes = len(discover_episodes(EXAMPLE_RAW))
    assert episodes >= 2
    ran = example_build["ingest"].executions()
    assert all(ran[s] == episodes for s in ("ingest", "hands", "masks", "frames", "actions")), ran
    ran = example_build["result"].report.executions()
    assert ran["canonical"] == episodes and ran["export"] == 1
    assert example_build["result"].report.failures() == []


def test_dataset_loads_with_lerobot_and_yields_action_chunks(example_build: dict) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    summary = example_build["result"].summary
    path = example_build["result"].dataset_path
    fps = summary["fps"]
    dataset = LeRobotDataset(summary["repo_id"], root=path, delta_timestamps={"action": [i / fps for i in range(20)]})
    assert dataset.num_episodes == summary["episodes"]
    item = dataset[3]
    assert tuple(item["action"].shape) == (20, 10)
    assert tuple(item["observation.state"].shape) == (10,)
    assert tuple(item["observation.images.cam"].shape) == (3, 480, 640)
    rotation_6d = item["action"][0, 3:9].numpy()
    assert np.allclose(np.linalg.norm(rotation_6d[:3]), 1, atol=1e-4) and np.allclose(np.linalg.norm(rotation_6d[3:]), 1, atol=1e-4)
    points, labels = unpack_cloud(item["point_cloud"].numpy(), item["point_cloud_label"].numpy())
    assert (labels == LABEL_CER).sum() > 100 and (labels == LABEL_SCENE).sum() > 1000
    assert np.all(points[labels == LABEL_CER, 3:] == 0), "the CER is black"
    provenance = json.loads((path / "meta" / "ved_data.json").read_text())
    assert provenance["variant"] == "mask+cer" and provenance["cer_design"] == "gripper"
    assert provenance["camera"]["fx"] > 0 and provenance["workspace_crop"]["min"] == [-0.5, -0.6, 0.3]


def test_dataset_frames_equal_the_valid_frames_of_the_capture(example_build: dict) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    kept = _kept_frames(example_build["result"].report)
    summary = example_build["result"].summary
    dataset = LeRobotDataset(summary["repo_id"], root=example_build["result"].dataset_path)
    assert len(dataset) == sum(kept.values()) == summary["frames"]
    raw_frames = sum(len(list((ep / "color").iterdir())) for ep in discover_episodes(EXAMPLE_RAW))
    assert sum(kept.values()) >= 0.9 * raw_frames, "the hand should be tracked in nearly every example frame"


def test_rerun_runs_no_stage(example_build: dict) -> None:
    workspace = example_build["workspace"]
    again = api.ingest(EXAMPLE_RAW, "pour_balls", workspace)
    assert sum(again.executions().values()) == 0
    again = api.canonicalize(workspace, RunOptions(cer_design="gripper"))
    assert sum(again.report.executions().values()) == 0
    assert all(row.state == "done" for row in api.status(workspace))


def test_changing_voxel_size_reruns_only_canonical_and_export(example_build: dict) -> None:
    workspace = example_build["workspace"]
    episodes = len(discover_episodes(EXAMPLE_RAW))
    changed = api.canonicalize(workspace, RunOptions(cer_design="gripper"), overrides=["cloud.voxel_size=0.01"])
    assert dict(changed.report.executions()) == {"canonical": episodes, "export": 1}
    # artifacts are keyed by their inputs and parameters: switching back finds the earlier ones
    back = api.canonicalize(workspace, RunOptions(cer_design="gripper"))
    assert sum(back.report.executions().values()) == 0


def test_raw_data_is_never_written(example_build: dict) -> None:
    assert tree_fingerprint(EXAMPLE_RAW) == example_build["raw_before"]


def test_depth_view_is_made_only_when_asked_and_reaches_the_dataset(example_build: dict) -> None:
    """The canonical depth view costs a median and a patch per frame: only `--with-depth` makes it."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    plain = example_build["result"].report.episodes[0].artifact("canonical")[0]
    assert not artifacts.ViewSequence(plain / artifacts.VIEWS_FILE).has_depth
    result = api.canonicalize(example_build["workspace"], RunOptions(cer_design="gripper", with_depth=True))
    assert result.report.executions()["canonical"] == len(discover_episodes(EXAMPLE_RAW))
    views = artifacts.ViewSequence(result.report.episodes[0].artifact("canonical")[0] / artifacts.VIEWS_FILE)
    assert views.has_depth and views.depth_mm(0).dtype == np.uint16 and views.depth_mm(0).max() > 0
    dataset = LeRobotDataset(result.summary["repo_id"], root=result.dataset_path)
    assert tuple(dataset[0]["observation.images.cam_depth"].shape)[-2:] == (480, 640)
