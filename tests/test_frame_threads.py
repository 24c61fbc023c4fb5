"""Stage outputs do not depend on how many frame threads compute them (`ved_data.prefetch`).

The masks, canonical and export stages work on several frames at once; results are taken in frame
order, so one thread and several must give byte-identical artifacts. Real pipeline, one real
example episode."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from conftest import ONE_EPISODE, ONE_EPISODE_NUM_POINTS
from ved_data import api
from ved_data.prefetch import FRAME_THREADS_ENV
from ved_data.stages.base import RunOptions

COMPARED_STAGES = ("hands", "masks", "canonical")


def _artifact_files(workspace: Path) -> dict[str, bytes]:
    files = {}
    for stage in COMPARED_STAGES:
        for path in sorted((workspace / "episodes").glob(f"*/{stage}/*/*")):
            if path.is_file() and path.name != "manifest.json":
                files[str(path.relative_to(workspace))] = path.read_bytes()
    for path in sorted((workspace / "datasets").rglob("*")):
        if path.is_file() and path.name != "manifest.json":
            files[str(path.relative_to(workspace))] = path.read_bytes()
    return files


def _build(raw: Path, workspace: Path, threads: int, monkeypatch: pytest.MonkeyPatch) -> dict[str, bytes]:
    monkeypatch.setenv(FRAME_THREADS_ENV, str(threads))
    api.ingest(raw, "pour_balls", workspace)
    api.canonicalize(workspace, RunOptions(), [f"export.num_points={ONE_EPISODE_NUM_POINTS}"])
    return _artifact_files(workspace)


def test_one_thread_and_several_give_identical_artifacts(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    raw = tmp_path / "raw"
    shutil.copytree(ONE_EPISODE, raw / ONE_EPISODE.name)  # both runs read the same raw paths (kept in the artifacts)
    threaded = _build(raw, tmp_path / "threads3", 3, monkeypatch)
    single = _build(raw, tmp_path / "threads1", 1, monkeypatch)
    assert any("/masks/" in name for name in threaded) and any(name.endswith(".parquet") for name in threaded)
    assert single.keys() == threaded.keys()
    assert [name for name in single if single[name] != threaded[name]] == []
