"""Stage code fingerprints: a stage whose code changed needs a version bump or an explicit "output unchanged".

The first test is the guard itself (it compares the repository's code with the committed record); the
others run the same check on a copy of the package with a stage's code edited, so they prove the guard
fires, names the stage and the changed file, ignores docstring and comment edits, and that the refresh
command resolves it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from ved_data.stages import STAGE_NAMES
from ved_data.stages.fingerprint import (
    PACKAGE_ROOT,
    RECORD_PATH,
    FingerprintError,
    current_fingerprints,
    discover_stages,
    main,
    read_record,
    stale_stages,
    update,
)


def test_every_stage_code_matches_its_recorded_fingerprint():
    problems = stale_stages(current_fingerprints(), read_record())
    assert not problems, "stage code and code_fingerprints.json disagree (docs/caching.md):\n" + "\n".join(problems.values())


def test_the_static_stage_list_is_the_pipeline_s():
    assert [stage.name for stage in discover_stages()] == list(STAGE_NAMES)


@pytest.fixture()
def package_copy(tmp_path: Path) -> tuple[Path, Path]:
    """A copy of ved_data/ and of the record, to edit freely."""
    root = tmp_path / "ved_data"
    shutil.copytree(PACKAGE_ROOT, root, ignore=shutil.ignore_patterns("__pycache__"))
    record = tmp_path / "code_fingerprints.json"
    shutil.copy(RECORD_PATH, record)
    return root, record


def masks_version() -> int:
    """The masks stage's version now (other work may bump it; the tests must not care)."""
    return next(stage.version for stage in discover_stages() if stage.name == "masks")


def _add_statement(path: Path) -> None:
    """A real code change: one more module-level statement."""
    path.write_text(path.read_text() + "\nEXTRA_SETTING = 1\n")


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{old!r} not in {path}"
    path.write_text(text.replace(old, new, 1))


def test_a_code_change_without_a_bump_fails_naming_the_stage_and_the_command(package_copy):
    root, record = package_copy
    _add_statement(root / "stages" / "masks.py")
    problems = stale_stages(current_fingerprints(root), read_record(record))
    assert set(problems) == {"masks"}
    assert "stages/masks.py" in problems["masks"]
    assert f"version is still {masks_version()}" in problems["masks"]
    assert "--update --stage masks --bump" in problems["masks"] and "--unchanged" in problems["masks"]


def test_a_change_in_a_library_module_flags_every_stage_that_imports_it(package_copy):
    root, record = package_copy
    _add_statement(root / "retarget" / "filtering.py")
    problems = stale_stages(current_fingerprints(root), read_record(record))
    assert "actions" in problems and "retarget/filtering.py" in problems["actions"]
    assert "masks" not in problems and "ingest" not in problems


def test_docstrings_comments_and_formatting_do_not_count(package_copy):
    root, record = package_copy
    path = root / "stages" / "masks.py"
    text = path.read_text()
    first_quote = text.index('"""') + 3
    text = text[:first_quote] + "A reworded docstring. " + text[first_quote:]
    path.write_text(text + "\n\n# a comment\n")
    assert stale_stages(current_fingerprints(root), read_record(record)) == {}


def test_bump_raises_the_version_in_source_once_and_records_it(package_copy):
    root, record = package_copy
    source, v = root / "stages" / "masks.py", masks_version()
    _add_statement(source)
    update(["masks"], "bump", root, record)
    assert f"    version = {v + 1}\n" in source.read_text()
    assert read_record(record)["masks"]["version"] == v + 1
    assert stale_stages(current_fingerprints(root), read_record(record)) == {}
    update(["masks"], "bump", root, record)  # re-run after merge: the version is already above the old record
    assert f"    version = {v + 1}\n" in source.read_text()


def test_a_hand_bump_is_recorded_without_bumping_again(package_copy):
    root, record = package_copy
    source, v = root / "stages" / "masks.py", masks_version()
    _edit(source, f"    version = {v}\n", f"    version = {v + 1}\n")
    _add_statement(source)
    problems = stale_stages(current_fingerprints(root), read_record(record))
    assert f"{v} -> {v + 1}" in problems["masks"]
    update(["masks"], "bump", root, record)
    assert f"    version = {v + 1}\n" in source.read_text()
    assert stale_stages(current_fingerprints(root), read_record(record)) == {}


def test_unchanged_records_the_code_and_keeps_the_version(package_copy):
    root, record = package_copy
    source = root / "stages" / "masks.py"
    _add_statement(source)
    update(["masks"], "unchanged", root, record)
    assert f"    version = {masks_version()}\n" in source.read_text()
    assert stale_stages(current_fingerprints(root), read_record(record)) == {}


def test_unchanged_refuses_a_changed_version(package_copy):
    root, record = package_copy
    v = masks_version()
    _edit(root / "stages" / "masks.py", f"    version = {v}\n", f"    version = {v + 1}\n")
    with pytest.raises(FingerprintError, match="use --bump"):
        update(["masks"], "unchanged", root, record)


def test_a_record_with_merge_conflict_markers_says_what_to_do(package_copy):
    _, record = package_copy
    text = record.read_text()
    record.write_text("<<<<<<< HEAD\n" + text + "=======\n" + text + ">>>>>>> branch\n")
    with pytest.raises(FingerprintError, match="merge-conflict markers"):
        read_record(record)


def test_the_check_command_exits_zero_on_the_repository(capsys):
    assert main([]) == 0
    assert json.loads(RECORD_PATH.read_text())["stages"].keys() == set(STAGE_NAMES)
