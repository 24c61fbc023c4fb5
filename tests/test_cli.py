"""The command line as a user runs it: real `ved-data` processes, messages on bad input, status, clean."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from conftest import write_raw_episode

CLI = str(Path(sys.executable).with_name("ved-data"))


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CLI, *args], capture_output=True, text=True, timeout=600)


def test_bad_capture_is_one_clear_line_and_a_nonzero_exit(tmp_path: Path) -> None:
    folder = write_raw_episode(tmp_path / "raw" / "ep", camera={"width": 64, "height": 48, "fx": 0, "fy": 60.0, "cx": 31.5, "cy": 23.5})
    done = _run("ingest", str(tmp_path / "raw"), "--task", "pour_balls", "-w", str(tmp_path / "ws"))
    assert done.returncode == 1
    assert "ep" in done.stderr and "capture.json" in done.stderr and "camera.fx" in done.stderr
    assert "Traceback" not in done.stderr
    assert folder.is_dir()


def test_unknown_task_names_the_shipped_recipes(tmp_path: Path) -> None:
    write_raw_episode(tmp_path / "raw" / "ep")
    done = _run("ingest", str(tmp_path / "raw"), "--task", "juggling", "-w", str(tmp_path / "ws"))
    assert done.returncode == 1 and "no recipe named 'juggling'" in done.stderr and "pour_balls" in done.stderr
    assert "Traceback" not in done.stderr


def test_status_and_clean_on_the_example(example_build: dict, tmp_path: Path) -> None:
    workspace = tmp_path / "ws"
    shutil.copytree(example_build["workspace"], workspace)
    status = _run("status", "-w", str(workspace))
    assert status.returncode == 0, status.stderr
    for stage in ("ingest", "hands", "masks", "frames", "actions", "canonical"):
        assert stage in status.stdout
    assert "done" in status.stdout and "failed" not in status.stdout and "kB" in status.stdout
    cleaned = _run("clean", "--stage", "masks", "-w", str(workspace))
    assert cleaned.returncode == 0, cleaned.stderr
    assert "masks, canonical, export" in cleaned.stdout
    episodes = workspace / "episodes"
    assert not any(episodes.glob("*/masks")) and not any(episodes.glob("*/canonical"))
    assert any(episodes.glob("*/frames")) and not any((workspace / "datasets").glob("*/export"))
    after = _run("status", "-w", str(workspace))
    assert "missing" in after.stdout
