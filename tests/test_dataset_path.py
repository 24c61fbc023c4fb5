"""The stable dataset path: `canonicalize` shows its dataset at `<workspace>/lerobot/<repo_id>` (a symlink to
the content-addressed export artifact, or a copy where symlinks are unavailable), and the commands that
read a dataset take that path or the repo id."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ONE_EPISODE_NUM_POINTS
from ved_data import api
from ved_data.errors import VedError
from ved_data.workspace import LINK_INFO_SUFFIX, Workspace, show_dataset_at

CLI = str(Path(sys.executable).with_name("ved-data"))


def _fake_dataset(folder: Path, marker: str) -> Path:
    (folder / "meta").mkdir(parents=True)
    (folder / "meta" / "info.json").write_text(json.dumps({"marker": marker}))
    return folder


def _marker(dataset: Path) -> str:
    return json.loads((dataset / "meta" / "info.json").read_text())["marker"]


def _no_symlinks(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args, **kwargs):
        raise OSError(1, "Operation not permitted (a filesystem without symlinks)")

    monkeypatch.setattr(os, "symlink", refuse)


def test_the_link_is_relative_and_follows_the_newest_artifact(tmp_path: Path) -> None:
    ws = Workspace(tmp_path / "ws")
    first = _fake_dataset(ws.datasets_root / "d" / "export" / "key1" / "dataset", "first")
    second = _fake_dataset(ws.datasets_root / "d" / "export" / "key2" / "dataset", "second")
    link = ws.dataset_link("org/name")
    assert show_dataset_at(link, first) == "symlink"
    assert link.is_symlink() and not os.path.isabs(os.readlink(link)) and _marker(link) == "first"
    assert show_dataset_at(link, second) == "symlink" and _marker(link) == "second"
    assert _marker(first) == "first", "the artifacts stay as they are"
    moved = tmp_path / "moved"
    shutil.move(ws.root, moved)  # a relative link survives moving the workspace
    assert _marker(moved / "lerobot" / "org" / "name") == "second"


def test_without_symlinks_the_dataset_is_copied_once_and_replaced_whole(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _no_symlinks(monkeypatch)
    ws = Workspace(tmp_path / "ws")
    first = _fake_dataset(ws.datasets_root / "d" / "export" / "key1" / "dataset", "first")
    second = _fake_dataset(ws.datasets_root / "d" / "export" / "key2" / "dataset", "second")
    link = ws.dataset_link("org/name")
    assert show_dataset_at(link, first) == "copy"
    assert link.is_dir() and not link.is_symlink() and _marker(link) == "first"
    (link / "meta" / "seen.txt").write_text("a file only in the copy")
    assert show_dataset_at(link, first) == "copy"
    assert (link / "meta" / "seen.txt").is_file(), "an up-to-date copy is not copied again"
    assert show_dataset_at(link, second) == "copy"
    assert _marker(link) == "second" and not (link / "meta" / "seen.txt").exists()
    info = json.loads(link.with_name("name" + LINK_INFO_SUFFIX).read_text())
    assert info["how"] == "copy" and info["artifact"].endswith("key2/dataset")
    assert sorted(p.name for p in link.parent.iterdir()) == ["name", "name" + LINK_INFO_SUFFIX]


def test_a_repo_id_that_could_leave_the_workspace_is_refused(tmp_path: Path) -> None:
    for bad in ("../outside", "org/../../x", "/abs/path", "a/b/c", ""):
        with pytest.raises(VedError, match="ORG/NAME"):
            Workspace(tmp_path).dataset_link(bad)


def test_a_dataset_is_found_by_path_by_repo_id_or_in_lerobot_s_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    ws = Workspace(tmp_path / "ws")
    artifact = _fake_dataset(ws.datasets_root / "d" / "export" / "key1" / "dataset", "workspace")
    show_dataset_at(ws.dataset_link("org/name"), artifact)
    home = tmp_path / "hf_lerobot"
    _fake_dataset(home / "other" / "set", "lerobot-home")
    monkeypatch.setenv("HF_LEROBOT_HOME", str(home))
    assert _marker(api.resolve_dataset(str(artifact), ws.root)) == "workspace"
    assert api.resolve_dataset("org/name", ws.root) == ws.dataset_link("org/name")
    assert _marker(api.resolve_dataset("other/set", ws.root)) == "lerobot-home"
    with pytest.raises(VedError) as error:
        api.resolve_dataset("org/missing", ws.root)
    message = str(error.value)
    assert "'org/missing'" in message and str(ws.dataset_link("org/missing")) in message and str(home) in message


def test_canonicalize_returns_the_stable_path_and_lerobot_loads_it(one_episode_dataset: tuple[Path, str], tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path, repo_id = one_episode_dataset
    assert path.parts[-3:] == ("lerobot", *repo_id.split("/")) and path.is_symlink()
    artifact = path.resolve()
    assert artifact.parent.parent.name == "export", "the link shows the content-addressed export artifact"
    linked = LeRobotDataset(repo_id, root=path)
    _no_symlinks(monkeypatch)
    copy = tmp_path / "ws" / "lerobot" / repo_id
    assert show_dataset_at(copy, artifact) == "copy"
    copied = LeRobotDataset(repo_id, root=copy)
    assert len(copied) == len(linked) > 0 and copied.num_episodes == linked.num_episodes
    assert (copied[0]["action"] == linked[0]["action"]).all()


def test_the_cli_prints_the_stable_path_and_view_takes_the_repo_id(one_episode_dataset: tuple[Path, str], tmp_path: Path) -> None:
    path, repo_id = one_episode_dataset
    workspace = path.parents[2]
    done = subprocess.run([CLI, "canonicalize", "-w", str(workspace), "--jobs", "1",
                           "--set", f"export.num_points={ONE_EPISODE_NUM_POINTS}"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert f"dataset: {path}" in done.stdout
    viewed = subprocess.run([CLI, "view", "--dataset", repo_id, "-w", str(workspace), "--save", str(tmp_path / "v.rrd")],
                            capture_output=True, text=True, timeout=600)
    assert viewed.returncode == 0, viewed.stderr
    assert (tmp_path / "v.rrd").stat().st_size > 0
    missing = subprocess.run([CLI, "view", "--dataset", "org/none", "-w", str(workspace)], capture_output=True, text=True, timeout=600)
    assert missing.returncode == 1 and "no LeRobot dataset" in missing.stderr and "Traceback" not in missing.stderr
