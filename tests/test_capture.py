"""The raw capture contract: every bad input gives the message a user sees, naming file, frame, problem."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import tree_fingerprint, write_raw_episode
from ved_data.capture import discover_episodes, open_episode, validate_frames
from ved_data.errors import CaptureError
from ved_data.pipeline import run_episodes
from ved_data.recipe import load_recipe
from ved_data.stages.base import RunOptions
from ved_data.workspace import Workspace


def _error_for(folder: Path) -> CaptureError:
    with pytest.raises(CaptureError) as info:
        validate_frames(open_episode(folder))
    return info.value


def test_valid_episode_opens(tmp_path: Path) -> None:
    episode = open_episode(write_raw_episode(tmp_path / "ep"))
    validate_frames(episode)
    assert episode.num_frames == 3
    assert episode.read_color(0).shape == (48, 64, 3)
    depth = episode.read_depth_m(1)
    assert depth.dtype == np.float32 and 0.59 < float(depth.mean()) < 0.61


def test_missing_frame_names_file_and_frame(tmp_path: Path) -> None:
    folder = write_raw_episode(tmp_path / "ep", n_frames=4)
    (folder / "depth" / "000002.png").unlink()
    error = _error_for(folder)
    assert "000002.png" in str(error) and "frame 2" in str(error) and "depth frame is missing" in str(error)


def test_unreadable_frame(tmp_path: Path) -> None:
    folder = write_raw_episode(tmp_path / "ep")
    (folder / "color" / "000001.png").write_bytes(b"not a png at all")
    error = _error_for(folder)
    assert error.frame == 1 and error.path.name == "000001.png"
    assert "cannot be read" in str(error)


def test_size_mismatch_between_colour_and_depth(tmp_path: Path) -> None:
    folder = write_raw_episode(tmp_path / "ep")
    cv2.imwrite(str(folder / "depth" / "000002.png"), np.full((24, 32), 600, np.uint16))
    error = _error_for(folder)
    assert error.frame == 2 and "depth is 32x24 but colour is 64x48" in str(error)


def test_colour_size_differs_from_capture_json(tmp_path: Path) -> None:
    folder = write_raw_episode(tmp_path / "ep")
    meta = json.loads((folder / "capture.json").read_text())
    meta["camera"]["width"] = 640
    meta["camera"]["cx"] = 319.5
    (folder / "capture.json").write_text(json.dumps(meta))
    error = _error_for(folder)
    assert error.frame == 0 and "capture.json says 640x48" in str(error)


def test_non_uint16_depth(tmp_path: Path) -> None:
    folder = write_raw_episode(tmp_path / "ep")
    cv2.imwrite(str(folder / "depth" / "000001.png"), np.full((48, 64), 60, np.uint8))
    error = _error_for(folder)
    assert error.frame == 1 and "single-channel uint16, got uint8" in str(error)


def test_non_monotonic_timestamps(tmp_path: Path) -> None:
    folder = write_raw_episode(tmp_path / "ep", n_frames=4, timestamps=[0.0, 0.1, 0.1, 0.3])
    with pytest.raises(CaptureError) as info:
        open_episode(folder)
    assert info.value.frame == 2 and "not strictly increasing" in str(info.value)
    assert info.value.path.name == "capture.json"


def test_empty_episode(tmp_path: Path) -> None:
    folder = write_raw_episode(tmp_path / "ep", n_frames=0, timestamps=[])
    with pytest.raises(CaptureError, match="empty episode"):
        open_episode(folder)


@pytest.mark.parametrize(
    "camera, problem",
    [
        ({"width": 64, "height": 48, "fx": -60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5}, "camera.fx"),
        ({"width": 64, "height": 48, "fx": 60.0, "fy": 60.0, "cx": 200.0, "cy": 23.5}, "principal point"),
        ({"width": 64, "height": 48, "fx": 60.0, "cx": 31.5, "cy": 23.5}, "camera.fy: Field required"),
    ],
)
def test_bad_intrinsics(tmp_path: Path, camera: dict, problem: str) -> None:
    folder = write_raw_episode(tmp_path / "ep", camera=camera)
    with pytest.raises(CaptureError) as info:
        open_episode(folder)
    assert problem in str(info.value) and "capture.json" in str(info.value)


def test_depth_must_be_registered(tmp_path: Path) -> None:
    folder = write_raw_episode(tmp_path / "ep", depth_registered_to_color=False)
    with pytest.raises(CaptureError, match="depth_registered_to_color"):
        open_episode(folder)


def test_discover_requires_episodes(tmp_path: Path) -> None:
    with pytest.raises(CaptureError, match="no episode folders"):
        discover_episodes(tmp_path)


def test_bad_episode_stops_only_itself_and_raw_is_untouched(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    write_raw_episode(raw / "ep_a")
    bad = write_raw_episode(raw / "ep_b")
    write_raw_episode(raw / "ep_c")
    (bad / "color" / "000001.png").write_bytes(b"broken")
    before = tree_fingerprint(raw)
    ws = Workspace(tmp_path / "ws")
    report = run_episodes(ws, discover_episodes(raw), ["ingest"], load_recipe("pour_balls"), RunOptions())
    assert report.executions()["ingest"] == 2
    failures = report.failures()
    assert [(f[0], f[1]) for f in failures] == [("ep_b", "ingest")]
    assert "000001.png: frame 1: colour image cannot be read" in failures[0][2]
    assert ws.failure_file("ep_b", "ingest").is_file()
    assert tree_fingerprint(raw) == before
