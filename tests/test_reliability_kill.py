"""Reliability (issue #17): `kill -9` at several points of `ingest` and `canonicalize`, as real
processes, then a re-run: artifacts and dataset byte-identical to an uninterrupted run (which also
shows the export is reproducible, meta/stats.json included), no leftovers.

The canonicalize half uses a real hand: the first 6 frames of a bundled example episode, beside a
generated episode with no hand (so each run is a real partial run, exit code 3). The module
ingests them once, then moves the raw root, as a user reorganising their disk would.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from conftest import EXAMPLE_RAW, write_raw_episode
from test_reliability import CLI, _cli, _flat, leftovers

GOOD_FRAMES = 6
POLL_S = 0.02


def _copy_first_frames(source: Path, target: Path, frames: int) -> None:
    meta = json.loads((source / "capture.json").read_text())
    if meta.get("timestamps"):
        meta["timestamps"] = meta["timestamps"][:frames]
    for sub in ("color", "depth"):
        (target / sub).mkdir(parents=True)
        for index in range(frames):
            shutil.copy2(next((source / sub).glob(f"{index:06d}.*")), target / sub)
    (target / "capture.json").write_text(json.dumps(meta))


def _file_bytes(root: Path) -> dict[str, bytes]:
    """Every file under root; manifests without the run's timing and --output (what may differ)."""
    out: dict[str, bytes] = {}
    for path in sorted(root.rglob("*")):
        if path.is_file() and not path.is_symlink():
            data = path.read_bytes()
            if path.name == "manifest.json":
                manifest = json.loads(data)
                manifest.pop("seconds", None)
                manifest.get("options", {}).pop("output", None)
                data = json.dumps(manifest, sort_keys=True).encode()
            out[str(path.relative_to(root))] = data
    return out


def _kill_when(args: list[str], pattern_root: Path, pattern: str, cwd: Path | None = None, delay: float = 0.0) -> None:
    """Start the CLI, SIGKILL it as soon as `pattern` (a glob under pattern_root) exists."""
    process = subprocess.Popen([CLI, *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while not list(pattern_root.glob(pattern)):
        assert process.poll() is None, f"finished before {pattern} appeared"
        assert time.monotonic() < deadline
        time.sleep(POLL_S)
    time.sleep(delay)
    os.kill(process.pid, signal.SIGKILL)
    assert process.wait(timeout=60) == -signal.SIGKILL


@pytest.fixture(scope="module")
def moved_workspace(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("kill")
    first_place = base / "raw"
    _copy_first_frames(EXAMPLE_RAW / "episode_001", first_place / "episode_000", GOOD_FRAMES)
    write_raw_episode(first_place / "episode_001", n_frames=3)
    ws = base / "ws"
    result = _cli("ingest", str(first_place), "--task", "pour_balls", "-w", str(ws), "-j", "1",
                  "--set", "export.num_points=1024")
    assert result.returncode == 3, result.stderr  # a real partial run: one episode has no hand
    assert "episode_001 at actions" in _flat(result.stderr)
    moved = base / "moved" / "raw"
    moved.parent.mkdir()
    first_place.rename(moved)
    return {"ws": ws, "raw": moved}


def test_canonicalize_killed_twice_recovers_byte_identically(moved_workspace: dict[str, Path], tmp_path: Path) -> None:
    raw = moved_workspace["raw"]
    reference, ws = tmp_path / "reference", tmp_path / "ws"
    shutil.copytree(moved_workspace["ws"], ws, symlinks=True)
    gone = _cli("canonicalize", "-w", str(ws))
    assert gone.returncode == 1 and "is gone" in _flat(gone.stderr) and "Traceback" not in gone.stderr
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    again = _cli("ingest", os.path.relpath(raw, elsewhere), "--task", "pour_balls", "-w", str(ws), "-j", "1", cwd=elsewhere)
    assert again.returncode == 3 and "re-pointing the ingest artifact" in _flat(again.stderr)  # typed relative, elsewhere
    shutil.copytree(ws, reference, symlinks=True)

    # the reference run, with a cached `ingest` started while it runs: the ingest waits, canonicalize finishes
    log = tmp_path / "ingest.log"
    canonicalize = subprocess.Popen([CLI, "canonicalize", "-w", str(reference), "-j", "1"], cwd=elsewhere,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    while not (reference / "workspace.lock.json").exists():
        assert canonicalize.poll() is None
        time.sleep(POLL_S)
    with log.open("w") as sink:
        ingest = subprocess.Popen([CLI, "ingest", str(raw), "--task", "pour_balls", "-w", str(reference), "--wait"],
                                  stdout=sink, stderr=subprocess.STDOUT)
    _, stderr = canonicalize.communicate(timeout=600)
    assert canonicalize.returncode == 3, stderr  # the no-hand episode failed, the dataset was made
    assert ingest.wait(timeout=300) == 3 and "Traceback" not in log.read_text()
    assert "in use by `canonicalize`" in _flat(log.read_text())

    args = ["canonicalize", "-w", str(ws), "-j", "1", "--output", str(tmp_path / "out")]
    _kill_when(args, ws / "episodes", "episode_000/canonical/*.tmp-*", cwd=elsewhere)
    _kill_when(args, ws / "datasets", "*/export/*.tmp-*/dataset/meta", cwd=elsewhere, delay=0.5)
    final = _cli(*args, cwd=elsewhere)
    assert final.returncode == 3 and "Traceback" not in final.stderr

    assert _file_bytes(ws / "episodes") == _file_bytes(reference / "episodes")
    assert _file_bytes(ws / "datasets") == _file_bytes(reference / "datasets")  # stats.json included
    assert _file_bytes(tmp_path / "out") == _file_bytes(next((reference / "datasets").glob("*/export/*/dataset")))
    assert leftovers(ws) == [] and leftovers(tmp_path) == []


def test_ingest_killed_at_several_points_recovers_byte_identically(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    for index in range(2):
        write_raw_episode(raw / f"episode_{index:03d}", n_frames=3, seed=index)
    reference, ws = tmp_path / "reference", tmp_path / "ws"
    assert _cli("ingest", str(raw), "--task", "pour_balls", "-w", str(reference), "-j", "1").returncode == 1
    args = ["ingest", str(raw), "--task", "pour_balls", "-w", str(ws), "-j", "1"]
    _kill_when(args, ws / "episodes", "episode_000/hands/*.tmp-*")  # mid-stage: the model loads for ~1 s
    assert leftovers(ws / "episodes"), "the kill left a temporary folder behind"
    _kill_when(args, ws / "episodes", "episode_001/hands/*.tmp-*")  # the next run, one episode further
    assert (ws / "episodes" / "episode_000" / "actions.failed.json").is_file()
    final = _cli(*args)
    assert final.returncode == 1 and "Traceback" not in final.stderr
    assert _file_bytes(ws / "episodes") == _file_bytes(reference / "episodes")
    assert leftovers(ws) == []
