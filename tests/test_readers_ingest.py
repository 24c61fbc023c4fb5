"""`ingest` and `convert` on recordings of other formats: detected, converted into the workspace,
a bad recording failing alone with one clear message and no partial episode."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from conftest import EXAMPLE_RAW, TEST_DATA
from test_readers import FirstFrames
from ved_data import api
from ved_data.readers.folder import FolderReader
from ved_data.readers.rosbag import write_bag

CLI = str(Path(sys.executable).with_name("ved-data"))
INGEST_FRAMES = 6


def test_ingest_of_ros2_bags_converts_them_and_a_truncated_bag_fails_alone(tmp_path: Path) -> None:
    bags = tmp_path / "bags"
    write_bag(FirstFrames(FolderReader(EXAMPLE_RAW / "episode_000"), INGEST_FRAMES), bags / "good")
    write_bag(FirstFrames(FolderReader(EXAMPLE_RAW / "episode_001"), INGEST_FRAMES), bags / "bad")
    database = next((bags / "bad").glob("*.db3"))
    database.write_bytes(database.read_bytes()[: database.stat().st_size // 2])
    workspace = tmp_path / "ws"

    report = api.ingest(bags, "pour_balls", workspace, jobs=1)
    by_name = {episode.episode: episode for episode in report.episodes}
    assert sorted(by_name) == ["bad", "good"]
    assert by_name["bad"].failed.stage == "ingest" and str(bags / "bad") in by_name["bad"].failed.reason
    good = {outcome.stage: outcome.status for outcome in by_name["good"].outcomes}
    assert good["ingest"] == "ran" and good["hands"] == "ran"
    converted = api.converted_root(api.Workspace(workspace), bags, "ros2")
    assert sorted(p.name for p in converted.iterdir()) == ["good"]  # no partial episode for the bad bag
    rows = {(row.episode, row.stage): row for row in api.status(workspace)}
    assert rows[("bad", "ingest")].state == "failed" and rows[("good", "ingest")].state == "done"

    again = api.ingest(bags, "pour_balls", workspace, jobs=1)  # unchanged bags: nothing converted or run again
    good_again = next(e for e in again.episodes if e.episode == "good")
    assert {o.status for o in good_again.outcomes if o.stage in ("ingest", "hands")} == {"skipped"}


def test_cli_convert_writes_the_raw_layout_and_refuses_a_foreign_folder(tmp_path: Path) -> None:
    done = subprocess.run([CLI, "convert", str(TEST_DATA / "azure_kinect_mug"), str(tmp_path / "raw")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "converted 1, unchanged 0, failed 0 of 1 recording(s)" in done.stdout
    assert (tmp_path / "raw" / "recording" / "color" / "000000.jpg").is_file()
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    refused = subprocess.run([CLI, "convert", str(TEST_DATA / "azure_kinect_mug"), str(tmp_path / "mine"), "--format", "ros2"],
                             capture_output=True, text=True, timeout=300)
    assert refused.returncode == 1 and "holds files `ved-data convert` did not write" in refused.stderr
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"


def test_ingest_of_the_azure_kinect_recording_runs_its_capture_through_the_perception_stages(tmp_path: Path) -> None:
    """The real recording is one capture of a mug, no hand: ingest, hands, masks and frames run on it;
    the actions stage then stops with its own clear reason (no tracked span), not a reader error."""
    report = api.ingest(TEST_DATA / "azure_kinect_mug", "pour_balls", tmp_path / "ws", jobs=1)
    [episode] = report.episodes
    statuses = {outcome.stage: outcome.status for outcome in episode.outcomes}
    assert {statuses[s] for s in ("ingest", "hands", "masks", "frames")} == {"ran"}
    assert episode.failed.stage == "actions" and "no tracked span" in episode.failed.reason
