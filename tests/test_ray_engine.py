"""`--engine ray` (issue #18) on a real local Ray cluster with two worker CPUs, no mocks.

The episodes are the first frames of the three bundled example episodes (generated captures with a
real hand for MediaPipe). The module runs them once through the local engine (`--jobs 1`) as the
reference, starts one Ray cluster for all its tests, and shuts it down at the end. Wall times
are measured by `ved-data bench jobs --engine ray`, not here.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import ray
import torch

from conftest import EXAMPLE_RAW
from test_reliability_kill import _copy_first_frames
from ved_data import api
from ved_data.engines import RayEngine
from ved_data.engines.ray_cluster import ClusterError, check_cluster, look_from_node, storage_problems
from ved_data.engines.sharded_export import plan_shards
from ved_data.stages.base import RunOptions
from ved_data.workspace import TMP_MARKER, TRASH_MARKER

FRAMES = 6
SETTINGS = ["export.num_points=1024"]
REPO_ID = "ved-data/pour_balls_mask_cer_gripper"


def _artifact_bytes(workspace: Path) -> dict[str, bytes]:
    episodes = workspace / "episodes"
    return {str(p.relative_to(episodes)): p.read_bytes()
            for p in sorted(episodes.rglob("*")) if p.is_file() and p.name != "manifest.json"}  # manifests hold seconds


def _leftovers(workspace: Path) -> list[Path]:
    return [p for p in workspace.rglob("*") if TMP_MARKER in p.name or TRASH_MARKER in p.name]


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ray-raw") / "raw"
    for name in ("episode_000", "episode_001", "episode_002"):
        _copy_first_frames(EXAMPLE_RAW / name, root / name, FRAMES)
    return root


@pytest.fixture(scope="module")
def local(raw: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The reference: the same episodes through the local engine, one process."""
    ws = tmp_path_factory.mktemp("ray-local") / "ws"
    ingest = api.ingest(raw, "pour_balls", ws, SETTINGS, jobs=1)
    assert ingest.failures() == []
    ingest_bytes = _artifact_bytes(ws)
    result = api.canonicalize(ws, RunOptions(), jobs=1)
    return {"workspace": ws, "ingest_bytes": ingest_bytes, "result": result}


@pytest.fixture(scope="module")
def cluster():
    """One real local cluster (two worker CPUs) for the module; the engine joins it instead of starting one."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _dataset_items(root: Path) -> list[dict]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(REPO_ID, root=root)
    return [dataset[i] for i in range(len(dataset))]


def test_ray_artifacts_match_local_and_the_merged_dataset_matches_the_single_export(
        raw: Path, local: dict, cluster, tmp_path: Path) -> None:
    ws = tmp_path / "ws"
    engine = RayEngine(export_shards=2)
    done: list[str] = []
    ingest = api.ingest(raw, "pour_balls", ws, SETTINGS, engine=engine, on_episode_done=lambda r: done.append(r.episode))
    assert ingest.failures() == [] and sorted(done) == ["episode_000", "episode_001", "episode_002"]
    assert ingest.executions()["actions"] == 3
    assert _artifact_bytes(ws) == local["ingest_bytes"]

    result = api.canonicalize(ws, RunOptions(), engine=engine)
    assert result.report.executions() == {"canonical": 3, "export": 1}
    assert _artifact_bytes(ws) == _artifact_bytes(local["workspace"])  # every episode artifact, canonical included
    reference = local["result"]
    assert Path(result.summary["artifact"]).parent.name == Path(reference.summary["artifact"]).parent.name  # one cache key
    manifest = json.loads((Path(result.summary["artifact"]).parent / "manifest.json").read_text())
    assert manifest["counters"]["shards"] == 2

    merged, single = Path(result.dataset_path), Path(reference.dataset_path)
    for name in ("meta/info.json", "meta/ved_data.json"):
        assert json.loads((merged / name).read_text()) == json.loads((single / name).read_text()), name
    merged_items, single_items = _dataset_items(merged), _dataset_items(single)
    assert len(merged_items) == len(single_items) == 3 * FRAMES
    for index, (ours, theirs) in enumerate(zip(merged_items, single_items)):
        assert ours.keys() == theirs.keys()
        for key, value in theirs.items():  # decoded RGB frames, clouds, actions, episode/frame indices, task
            same = torch.equal(ours[key], value) if isinstance(value, torch.Tensor) else ours[key] == value
            assert same, f"frame {index}: {key} differs"
    merged_stats, single_stats = (json.loads((root / "meta/stats.json").read_text()) for root in (merged, single))
    assert merged_stats.keys() == single_stats.keys()
    for key, stats in single_stats.items():
        for stat, value in stats.items():
            assert np.allclose(merged_stats[key][stat], value, rtol=1e-5, atol=1e-6), (key, stat)

    again = api.canonicalize(ws, RunOptions(), jobs=1)  # the other engine finds everything done
    assert again.report.executions() == {} and again.report.skips()["export"] == 1
    assert _leftovers(ws) == []


class WorkerKiller(threading.Thread):
    """SIGKILLs the Ray worker whose temporary `stage` folder appears first (its name carries the pid)."""

    def __init__(self, ws: Path, stage: str):
        super().__init__()
        self.ws, self.stage, self.killed = ws, stage, {}

    def run(self) -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            for folder in (self.ws / "episodes").glob(f"*/{self.stage}/*{TMP_MARKER}*"):
                pid = int(folder.name.rsplit(TMP_MARKER, 1)[1].split("_")[0])
                self.killed.update(pid=pid, title=" ".join(psutil.Process(pid).cmdline()), episode=folder.parents[1].name)
                os.kill(pid, signal.SIGKILL)
                self.killed["mid_stage"] = folder.exists()  # not yet swapped into place: the stage was unfinished
                return
            time.sleep(0.02)

    def check(self) -> None:
        killed = self.killed
        assert killed, f"no {self.stage} stage was seen running"
        assert killed["pid"] != os.getpid() and killed["title"].startswith("ray::"), killed  # a Ray worker, not this process
        assert killed["mid_stage"], killed


def _ingest_killing_a_worker(raw: Path, ws: Path, max_retries: int):
    killer = WorkerKiller(ws, "hands")
    killer.start()
    try:
        report = api.ingest(raw, "pour_balls", ws, SETTINGS, engine=RayEngine(max_retries=max_retries))
    finally:
        killer.join()
    killer.check()
    return report, killer.killed


def test_a_worker_killed_mid_stage_is_retried_and_the_artifacts_are_identical(
        raw: Path, local: dict, cluster, tmp_path: Path) -> None:
    report, _ = _ingest_killing_a_worker(raw, tmp_path / "ws", max_retries=2)
    assert report.failures() == [] and report.executions()["actions"] == 3
    assert _artifact_bytes(tmp_path / "ws") == local["ingest_bytes"]
    assert _leftovers(tmp_path / "ws") == []


def test_a_worker_killed_with_no_retries_left_is_a_failed_episode_in_the_summary(
        raw: Path, local: dict, cluster, tmp_path: Path) -> None:
    report, killed = _ingest_killing_a_worker(raw, tmp_path / "ws", max_retries=0)
    [(episode, stage, reason)] = report.failures()
    assert (episode, stage) == (killed["episode"], "hands")
    assert reason.startswith("the Ray worker died 1 time(s)"), reason
    assert report.executions()["actions"] == 2  # the other episodes went on
    assert _leftovers(tmp_path / "ws") == []
    [row] = [r for r in api.status(tmp_path / "ws") if r.episode == episode and r.stage == "hands"]
    assert (row.state, row.detail) == ("failed", reason)  # `ved-data status` shows it as any failure
    again = api.ingest(raw, "pour_balls", tmp_path / "ws", SETTINGS, jobs=1)  # a re-run resumes it
    assert again.failures() == [] and again.executions() == {"hands": 1, "masks": 1, "frames": 1, "actions": 1}
    assert _artifact_bytes(tmp_path / "ws") == local["ingest_bytes"]


def test_a_node_that_sees_another_workspace_is_named(cluster, tmp_path: Path) -> None:
    """The start-up check's views come from a real task on the cluster's node."""
    probe = tmp_path / "probe"
    probe.write_text("what this node's folder holds")
    node = ray.nodes()[0]["NodeManagerAddress"]
    view = ray.get(ray.remote(look_from_node).remote(node, str(probe), str(tmp_path)))
    assert storage_problems([view], probe, "what this node's folder holds", tmp_path) == []
    [problem] = storage_problems([view], probe, "what the driver wrote", tmp_path)
    assert f"node {node}" in problem and f"sees another folder at {tmp_path}" in problem
    missing = ray.get(ray.remote(look_from_node).remote(node, str(tmp_path / "nowhere" / "probe"), str(tmp_path / "raw")))
    problems = storage_problems([missing], tmp_path / "nowhere" / "probe", "token", tmp_path / "raw")
    assert [p.split(" does not see ")[1] for p in problems] == [f"the workspace {tmp_path / 'nowhere'} (no probe there)",
                                                               f"the raw root {tmp_path / 'raw'}"]
    with pytest.raises(ClusterError, match="no node of the Ray cluster can hold one task .4 CPUs"):
        check_cluster(ray, tmp_path / "ws", tmp_path, RayEngine(num_cpus=4))


def test_shards_are_contiguous_in_episode_order_with_their_first_frame() -> None:
    shards = plan_shards({"c": 5, "a": 10, "b": 10, "d": 5}, 2)
    assert [(s.episodes, s.first_frame_index) for s in shards] == [(("a", "b"), 0), (("c", "d"), 20)]
    assert [s.episodes for s in plan_shards({"a": 1, "b": 1}, 8)] == [("a",), ("b",)]


def test_without_ray_the_engine_says_how_to_install_it(raw: Path, tmp_path: Path) -> None:
    """Ray made unimportable in a real CLI process (as on an install without the extra)."""
    program = ("import sys; sys.modules['ray'] = None; from ved_data_cli.app import main; "
               f"sys.argv = ['ved-data', 'ingest', {str(raw)!r}, '--task', 'pour_balls', '-w', {str(tmp_path / 'ws')!r}, "
               "'--engine', 'ray']; main()")
    result = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, timeout=120)
    assert result.returncode == 1
    message = " ".join(result.stderr.split())
    assert "--engine ray` needs Ray" in message and "pip install 'ved-data[ray]'" in message, message
    assert not (tmp_path / "ws").exists()  # refused before any work


def test_address_without_the_ray_engine_is_a_usage_error(raw: Path, tmp_path: Path) -> None:
    cli = Path(sys.executable).with_name("ved-data")
    result = subprocess.run([str(cli), "ingest", str(raw), "--task", "pour_balls", "-w", str(tmp_path / "ws"),
                             "--address", "auto"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "--address: needs --engine ray" in " ".join(result.stderr.split()), result.stderr
