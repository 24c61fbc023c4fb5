"""Reliability (issue #17): concurrent runs, retried failures, exit codes, usage and OS errors,
`--output` safety, moved raw roots, truncated frames, reproducible stats.

Each test reproduces one defect found on the old code with tiny generated episodes (no hand in
them, so ingest ends at `actions` with a clear failure: enough for everything before it). Runs
that must be real processes are; the kill-at-several-points test is in test_reliability_kill.py.
"""

from __future__ import annotations

import errno
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import write_raw_episode

CLI = str(Path(sys.executable).with_name("ved-data"))
NO_HAND_FAILURE = "no tracked span long enough to keep"


def _cli(*args: str, cwd: Path | None = None, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run([CLI, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd)


def _raw(root: Path, episodes: int = 2, frames: int = 3) -> Path:
    for i in range(episodes):
        write_raw_episode(root / f"episode_{i:03d}", n_frames=frames, seed=i)
    return root


def _flat(text: str) -> str:
    """Log text with rich's line wrapping undone."""
    return " ".join(text.split())


def _one_error_line(result: subprocess.CompletedProcess) -> str:
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert "Traceback" not in result.stderr + result.stdout
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ")
    return lines[0]


def _main(monkeypatch, capsys, *args: str) -> tuple[int, str]:
    """Run the CLI's entry point in this process (saves the imports a subprocess repeats): (exit code, error line)."""
    from ved_data_cli import app

    monkeypatch.setattr(sys, "argv", ["ved-data", *args])
    with pytest.raises(SystemExit) as stopped:
        app.main()
    stderr = capsys.readouterr().err
    errors = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert "Traceback" not in stderr and len(errors) == 1, stderr
    return stopped.value.code, _flat(errors[0])


def artifact_bytes(workspace: Path) -> dict[str, bytes]:
    """Every file of the per-episode artifacts; manifests without their timing (the one thing that varies)."""
    out: dict[str, bytes] = {}
    for path in sorted((workspace / "episodes").rglob("*")):
        if path.is_file():
            data = path.read_bytes()
            if path.name == "manifest.json":
                manifest = json.loads(data)
                manifest.pop("seconds", None)
                data = json.dumps(manifest, sort_keys=True).encode()
            out[str(path.relative_to(workspace))] = data
    return out


def _registered_workspace(raw: Path, ws: Path) -> Path:
    """A workspace that knows its raw root and recipe (what `ingest` records first), no stage run yet."""
    from ved_data.api import WorkspaceState
    from ved_data.recipe import load_recipe
    from ved_data.workspace import write_json_atomic

    write_json_atomic(ws / "workspace.json", WorkspaceState(raw.resolve(), load_recipe("pour_balls")).to_dict())
    return ws


def leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if ".tmp-" in p.name or ".trash-" in p.name]


# -- 1. the workspace lock ----------------------------------------------------------------------

HOLD_LOCK = """
import sys, time
from pathlib import Path
from ved_data.workspace import workspace_lock
ws, ready, release = map(Path, sys.argv[1:4])
with workspace_lock(ws, "test holder"):
    ready.touch()
    while not release.exists():
        time.sleep(0.05)
"""


def _wait_for(path: Path, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.05)


def test_a_second_writing_run_refuses_or_waits_and_status_does_not(tmp_path: Path) -> None:
    raw = _raw(tmp_path / "raw", episodes=1)
    ws = _registered_workspace(raw, tmp_path / "ws")
    ready, release = tmp_path / "ready", tmp_path / "release"
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(ws), str(ready), str(release)])
    try:
        _wait_for(ready)
        refused = _cli("ingest", str(raw), "--task", "pour_balls", "-w", str(ws))
        assert refused.returncode == 1
        line = _one_error_line(refused)
        assert "in use by `test holder`" in line and f"pid {holder.pid}" in line and "--wait" in line
        assert _cli("clean", "--stage", "hands", "-w", str(ws)).returncode == 1
        status = _cli("status", "-w", str(ws))  # read-only: no lock, no waiting
        assert status.returncode == 0 and "episode_000" in status.stdout
        log = tmp_path / "waiting.log"
        with log.open("w") as sink:
            waiting = subprocess.Popen([CLI, "ingest", str(raw), "--task", "pour_balls", "-w", str(ws), "--wait"],
                                       stdout=sink, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 120
        while "waiting for it to finish" not in _flat(log.read_text()):
            assert waiting.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        time.sleep(0.5)
        assert waiting.poll() is None, "a --wait run must block while the lock is held"
        release.touch()
        waiting.wait(timeout=120)
        stderr = log.read_text()
        assert "Traceback" not in stderr
        assert waiting.returncode == 1 and NO_HAND_FAILURE in stderr  # ran after the holder let go
    finally:
        release.touch()
        holder.wait(timeout=30)


def test_a_killed_lock_holder_leaves_no_stale_lock(tmp_path: Path) -> None:
    ws, ready = tmp_path / "ws", tmp_path / "ready"
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(ws), str(ready), str(tmp_path / "never")])
    _wait_for(ready)
    holder.kill()
    holder.wait(timeout=30)
    from ved_data.workspace import workspace_lock

    with workspace_lock(ws, "after the kill"):  # reclaimed at once, no waiting
        owner = json.loads((ws / "workspace.lock.json").read_text())
        assert owner["pid"] == os.getpid() and owner["command"] == "after the kill"


def test_two_concurrent_ingests_give_the_artifacts_of_one(tmp_path: Path) -> None:
    raw = _raw(tmp_path / "raw", episodes=1)
    single = tmp_path / "single"
    _cli("ingest", str(raw), "--task", "pour_balls", "-w", str(single), "-j", "1")
    ws = tmp_path / "ws"
    runs = [subprocess.Popen([CLI, "ingest", str(raw), "--task", "pour_balls", "-w", str(ws), "-j", "1", "--wait"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [run.communicate(timeout=300) for run in runs]
    for run, (stdout, stderr) in zip(runs, results):
        assert "Traceback" not in stderr and "FileNotFoundError" not in stderr
        assert run.returncode == 1 and "ingested 0/1" in stdout  # no hand: fails at actions, cleanly
    assert any("waiting for it to finish" in _flat(stderr) for _, stderr in results)
    assert artifact_bytes(ws) == artifact_bytes(single)
    assert leftovers(ws) == []


def test_clean_up_keeps_temporary_folders_of_a_live_process(tmp_path: Path) -> None:
    from ved_data.workspace import remove_leftovers, temporary_name

    live = tmp_path / temporary_name("abc").replace(f"{os.getpid()}_", f"{os.getppid()}_", 1)
    dead = tmp_path / temporary_name("abc").replace(f"{os.getpid()}_", "999999999_", 1)
    old_style = tmp_path / "abc.tmp-deadbeef"
    for folder in (live, dead, old_style):
        folder.mkdir()
    assert remove_leftovers(tmp_path) == 2
    assert [p.name for p in tmp_path.iterdir()] == [live.name]


# -- 2. failures are retried and their reasons shown ---------------------------------------------

def test_a_failed_stage_is_retried_and_its_reason_logged_each_run(tmp_path: Path, monkeypatch, caplog) -> None:
    """A failure that went away (a full disk, a wrong working directory) must not stay cached under its key."""
    import logging

    from ved_data import api
    from ved_data.errors import StageError
    from ved_data.stages.frames import FramesStage

    raw, ws = _raw(tmp_path / "raw", episodes=1), tmp_path / "ws"
    real_run = FramesStage.run

    def transient(self, ctx):
        raise StageError("a transient problem")

    monkeypatch.setattr(FramesStage, "run", transient)
    with caplog.at_level(logging.WARNING):
        first = api.ingest(raw, "pour_balls", ws)
    assert first.failures() == [("episode_000", "frames", "a transient problem")]
    assert "episode_000: stage frames failed: a transient problem" in caplog.text
    monkeypatch.setattr(FramesStage, "run", real_run)
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        again = api.ingest(raw, "pour_balls", ws)
    assert again.executions()["frames"] == 1 and again.skips()["hands"] == 1
    assert again.failures() == [("episode_000", "actions", again.failures()[0][2])]
    assert NO_HAND_FAILURE in caplog.text  # printed as it happens, not only in the summary


# -- 3. exit codes, usage errors, OS errors -------------------------------------------------------

@pytest.mark.parametrize("args", [
    ["ingest", "--bogus"],
    ["bogus"],
    ["ingest", "raw"],
    ["ingest", "raw", "--task", "pour_balls", "--jobs", "abc"],
    ["ingest", "raw", "--task", "pour_balls", "--jobs", "-3"],
    ["canonicalize", "--state", "maybe"],
])
def test_usage_errors_are_one_line_with_exit_code_2(tmp_path: Path, args: list[str]) -> None:
    result = _cli(*args, cwd=tmp_path)
    assert result.returncode == 2
    assert "--help" in _one_error_line(result)


def test_bad_values_and_a_file_as_workspace_are_one_line(tmp_path: Path, monkeypatch, capsys) -> None:
    raw = _raw(tmp_path / "raw", episodes=1)
    ws = _registered_workspace(raw, tmp_path / "ws")
    code, line = _main(monkeypatch, capsys, "clean", "--stage", "bogus", "-w", str(ws))
    assert code == 1 and "unknown stage 'bogus'" in line
    a_file = tmp_path / "a_file"
    a_file.write_text("not a workspace")
    for args in (["ingest", str(raw), "--task", "pour_balls"], ["status"], ["canonicalize"]):
        code, line = _main(monkeypatch, capsys, *args, "-w", str(a_file))
        assert code == 1 and "is a file, not a folder" in line
    assert a_file.read_text() == "not a workspace"


def test_exit_code_rule() -> None:
    """0 / 1 / 3 by how many episodes succeeded (a real partial run exiting 3: test_reliability_kill.py)."""
    from ved_data_cli.app import _run_exit_code

    assert (_run_exit_code(2, 2), _run_exit_code(0, 2), _run_exit_code(1, 2)) == (0, 1, 3)


def test_a_full_disk_is_one_line_and_a_rerun_recovers(tmp_path: Path, monkeypatch, capsys) -> None:
    """ENOSPC faked at the write boundary (artifact tables): no tmpfs can be mounted in the test."""
    from ved_data import artifacts
    from ved_data_cli import app

    raw, ws = _raw(tmp_path / "raw"), tmp_path / "ws"
    real_write = artifacts.write_table
    calls = []

    def full_disk(path, *args, **kwargs):
        calls.append(path)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(artifacts, "write_table", full_disk)
    monkeypatch.setattr(sys, "argv", ["ved-data", "ingest", str(raw), "--task", "pour_balls", "-w", str(ws), "-j", "1"])
    with pytest.raises(SystemExit) as stopped:
        app.main()
    assert stopped.value.code == 1
    stderr = capsys.readouterr().err
    err = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert "Traceback" not in stderr and len(err) == 1
    assert "no space left" in err[0] and "frames.parquet" in err[0] and "free some space" in err[0]
    assert len(calls) == 1, "the run stops at the first full-disk write instead of failing every episode"
    assert leftovers(ws) == []
    monkeypatch.setattr(artifacts, "write_table", real_write)
    with pytest.raises(SystemExit) as rerun:
        app.main()
    assert rerun.value.code == 1 and f"episode_001 at actions: {NO_HAND_FAILURE}" in capsys.readouterr().err


# -- 4. --output never deletes what ved-data did not write ----------------------------------------

def test_canonicalize_refuses_a_foreign_output_folder(tmp_path: Path, monkeypatch, capsys) -> None:
    ws = _registered_workspace(_raw(tmp_path / "raw", episodes=1), tmp_path / "ws")
    output = tmp_path / "out"
    (output / "other_dataset" / "meta").mkdir(parents=True)
    (output / "other_dataset" / "meta" / "info.json").write_text("{}")
    (output / "notes.txt").write_text("mine")
    before = sorted(str(p.relative_to(output)) for p in output.rglob("*"))
    code, line = _main(monkeypatch, capsys, "canonicalize", "-w", str(ws), "--output", str(output))
    assert code == 1 and "did not write" in line and "--force" in line
    assert sorted(str(p.relative_to(output)) for p in output.rglob("*")) == before
    a_file = tmp_path / "out.txt"
    a_file.write_text("mine")
    code, line = _main(monkeypatch, capsys, "canonicalize", "-w", str(ws), "--output", str(a_file))
    assert code == 1 and "is a file" in line and a_file.read_text() == "mine"
    assert not (ws / "episodes").exists(), "refused before any work"
    from ved_data.api import check_output

    (tmp_path / "empty").mkdir()
    check_output(tmp_path / "empty", force=False)
    check_output(tmp_path / "new", force=False)
    check_output(output, force=True)


# -- 5. raw paths: absolute, and a moved raw root -------------------------------------------------

def test_raw_paths_are_absolute_and_a_moved_raw_root_is_repointed(tmp_path: Path, caplog) -> None:
    import logging

    from ved_data import api, artifacts

    _raw(tmp_path / "place_a" / "raw")
    ws = tmp_path / "ws"
    result = _cli("ingest", "raw", "--task", "pour_balls", "-w", str(ws), "-j", "1", cwd=tmp_path / "place_a")
    assert result.returncode == 1 and NO_HAND_FAILURE in result.stderr
    frames = next((ws / "episodes" / "episode_000" / "ingest").glob("*/frames.parquet"))
    paths = artifacts.load_table(frames)["color_path"]
    assert all(Path(p).is_absolute() and Path(p).is_file() for p in paths)

    moved = tmp_path / "place_b" / "raw"
    moved.parent.mkdir()
    (tmp_path / "place_a" / "raw").rename(moved)
    from ved_data.api import raw_episode_folders, load_state
    from ved_data.errors import VedError
    from ved_data.workspace import Workspace

    with pytest.raises(VedError, match="is gone.*ved-data ingest NEW_PATH"):  # what canonicalize says, one line
        raw_episode_folders(Workspace(ws), load_state(Workspace(ws)))

    with caplog.at_level(logging.INFO):
        report = api.ingest(moved, "pour_balls", ws)
    assert report.executions()["ingest"] == 2  # re-pointed: same key, new paths
    assert report.executions()["hands"] == 0 and report.skips()["masks"] == 2  # nothing else recomputed
    assert "re-pointing the ingest artifact" in caplog.text
    frames = next((ws / "episodes" / "episode_000" / "ingest").glob("*/frames.parquet"))
    assert all(str(p).startswith(str(moved)) for p in artifacts.load_table(frames)["color_path"])
    assert json.loads((ws / "workspace.json").read_text())["raw_root"] == str(moved)


# -- 6. truncated frames ------------------------------------------------------------------------

def test_truncated_colour_jpeg_and_depth_png_fail_their_episode_naming_file_and_frame(tmp_path: Path) -> None:
    import cv2

    from ved_data.capture import read_color, read_depth_raw
    from ved_data.errors import CaptureError

    raw = _raw(tmp_path / "raw", episodes=3)
    jpeg = raw / "episode_000" / "color" / "000001.jpg"
    image = cv2.imread(str(raw / "episode_000" / "color" / "000001.png"))
    cv2.imwrite(str(jpeg), image)
    (raw / "episode_000" / "color" / "000001.png").unlink()
    jpeg.write_bytes(jpeg.read_bytes()[:-50])
    assert cv2.imread(str(jpeg)) is not None  # what the old reader did: grey rows and a warning on stderr
    depth = raw / "episode_001" / "depth" / "000002.png"
    depth.write_bytes(depth.read_bytes()[:-12])  # the IEND chunk cut off: decodes without complaint

    with pytest.raises(CaptureError, match="JPEG is truncated") as bad_jpeg:
        read_color(jpeg, 1)
    assert bad_jpeg.value.path == jpeg and bad_jpeg.value.frame == 1
    with pytest.raises(CaptureError, match="PNG is truncated"):
        read_depth_raw(depth, 2)
    corrupt = tmp_path / "corrupt.jpg"  # complete, but with zeros inside the entropy-coded data
    data = bytearray(cv2.imencode(".jpg", image)[1].tobytes())
    data[len(data) // 2: len(data) // 2 + 100] = bytes(100)
    corrupt.write_bytes(bytes(data))
    assert cv2.imread(str(corrupt)) is not None  # OpenCV decodes it, libjpeg only warns
    with pytest.raises(CaptureError, match="JPEG is corrupt \\(libjpeg: Corrupt JPEG data"):
        read_color(corrupt, 4)

    result = _cli("ingest", str(raw), "--task", "pour_balls", "-w", str(tmp_path / "ws"), "-j", "1")
    assert result.returncode == 1
    # the stage that decodes first reports it (ingest today; hands once ingest checks headers only)
    assert re.search(rf"episode_000 at (ingest|hands): {re.escape(str(jpeg))}: frame 1: colour JPEG is truncated", result.stderr)
    assert re.search(rf"episode_001 at (ingest|hands): {re.escape(str(depth))}: frame 2: depth PNG is truncated", result.stderr)
    assert f"episode_002 at actions: {NO_HAND_FAILURE}" in result.stderr  # the good one went on


# -- 7. reproducible stats.json -----------------------------------------------------------------

def test_stats_json_is_written_with_sorted_keys(tmp_path: Path) -> None:
    from ved_data.stages.export import sort_stats_keys

    (tmp_path / "meta").mkdir()
    stats = {"point_cloud": {"max": [1], "min": [0]}, "action": {"min": [0], "max": [1]}, "cer.pose": {"mean": [0.5]}}
    (tmp_path / "meta" / "stats.json").write_text(json.dumps(stats, indent=4))
    sort_stats_keys(tmp_path)
    text = (tmp_path / "meta" / "stats.json").read_text()
    assert json.loads(text) == stats
    assert text == json.dumps(dict(sorted((k, dict(sorted(v.items()))) for k, v in stats.items())), indent=4)
