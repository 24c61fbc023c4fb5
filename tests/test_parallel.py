"""`--jobs N` runs episodes in parallel processes with byte-identical artifacts, and a failing
episode never stops the others (wall-time figures come from `ved-data bench jobs`, not a test)."""

from __future__ import annotations

import shutil
from pathlib import Path

from conftest import EXAMPLE_RAW
from ved_data import api


def _artifact_bytes(workspace: Path) -> dict[str, bytes]:
    episodes = workspace / "episodes"
    return {
        str(p.relative_to(episodes)): p.read_bytes()
        for p in sorted(episodes.rglob("*"))
        if p.is_file() and p.name != "manifest.json"  # manifests hold wall-clock seconds
    }


def test_two_jobs_give_the_same_bytes_as_one_and_survive_a_bad_episode(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    for name in ("episode_000", "episode_001"):
        shutil.copytree(EXAMPLE_RAW / name, raw / name, ignore=shutil.ignore_patterns("ground_truth"))
    shutil.copytree(EXAMPLE_RAW / "episode_001", raw / "episode_broken", ignore=shutil.ignore_patterns("ground_truth"))
    (raw / "episode_broken" / "depth" / "000003.png").unlink()

    serial = api.ingest(raw, "pour_balls", tmp_path / "ws1", jobs=1)
    parallel = api.ingest(raw, "pour_balls", tmp_path / "ws2", jobs=2)
    for report in (serial, parallel):
        assert [e.episode for e in report.episodes] == ["episode_000", "episode_001", "episode_broken"]
        assert report.executions()["actions"] == 2
        assert [(e, s) for e, s, _ in report.failures()] == [("episode_broken", "ingest")]
        assert "000003.png: frame 3: depth frame is missing" in report.failures()[0][2]
    first, second = _artifact_bytes(tmp_path / "ws1"), _artifact_bytes(tmp_path / "ws2")
    assert first.keys() == second.keys() and len(first) > 10
    assert all(first[k] == second[k] for k in first), [k for k in first if first[k] != second[k]]
