"""Artifacts are published atomically: an interrupted stage never leaves something a later run trusts."""

from __future__ import annotations

from pathlib import Path

import pytest

from ved_data.workspace import atomic_artifact, read_manifest, remove_leftovers, write_json_atomic


def _publish(folder: Path, content: str) -> None:
    with atomic_artifact(folder) as tmp:
        (tmp / "data.txt").write_text(content)
        write_json_atomic(tmp / "manifest.json", {"key": content})


def test_publish_replaces_whole_folder(tmp_path: Path) -> None:
    target = tmp_path / "ep" / "stage"
    _publish(target, "one")
    _publish(target, "two")
    assert (target / "data.txt").read_text() == "two"
    assert read_manifest(target) == {"key": "two"}
    assert sorted(p.name for p in target.parent.iterdir()) == ["stage"]


@pytest.mark.parametrize("interruption", [RuntimeError("crash"), KeyboardInterrupt()])
def test_interrupted_stage_keeps_previous_artifact(tmp_path: Path, interruption: BaseException) -> None:
    target = tmp_path / "stage"
    _publish(target, "good")
    with pytest.raises(type(interruption)):
        with atomic_artifact(target) as tmp:
            (tmp / "data.txt").write_text("half-writ")
            raise interruption
    assert (target / "data.txt").read_text() == "good"
    assert read_manifest(target) == {"key": "good"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stage"]


def test_folder_without_manifest_is_not_trusted_and_leftovers_are_swept(tmp_path: Path) -> None:
    target = tmp_path / "stage"
    target.mkdir()
    (target / "data.txt").write_text("written before a crash, no manifest")
    assert read_manifest(target) is None
    (tmp_path / "stage.tmp-deadbeef").mkdir()
    (tmp_path / "stage.trash-cafebabe").mkdir()
    assert remove_leftovers(tmp_path) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["stage"]
