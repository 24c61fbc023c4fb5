"""Colour–depth pairing on a real recording whose depth is stored a frame late (the Fetch head camera).

The recording's colour frame t lines up with its depth frame t+1 (tests/data/fetch_pick_plush, all 40
frames); ingest must find that, re-pair, drop the frame left without a partner, and leave correctly
paired and static episodes alone.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import TEST_DATA, write_raw_episode
from ved_data import artifacts
from ved_data.bench.synthetic import run_stages
from ved_data.perception.stream_sync import estimate_depth_offset, paired_rows

FETCH = TEST_DATA / "fetch_pick_plush"
FETCH_CAMERA = json.loads((TEST_DATA / "real_labels" / "fetch_pick_plush" / "camera.json").read_text())
COLOURS = sorted((FETCH / "rgb").glob("*.jpg"))
DEPTHS = sorted((FETCH / "depth").glob("*.png"))


def _read_colour(index: int) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(COLOURS[index])), cv2.COLOR_BGR2RGB)


def _read_depth(index: int) -> np.ndarray:
    return cv2.imread(str(DEPTHS[index]), cv2.IMREAD_UNCHANGED).astype(np.float32) * 0.001


def test_the_recording_is_whole():
    assert len(COLOURS) == len(DEPTHS) == 40


@pytest.mark.parametrize("stored_shift, expected", [(0, 1), (1, 0), (2, -1)])
def test_offset_found_on_real_frames(stored_shift: int, expected: int):
    """Depth as stored (colour t with depth t) needs +1; re-paired by +1 it needs 0; by +2, -1."""
    count = len(COLOURS) - stored_shift
    estimate = estimate_depth_offset(count, _read_colour, lambda i: _read_depth(i + stored_shift))
    assert estimate.offset == expected
    assert estimate.informative_frames >= 10
    assert estimate.chamfer_px[expected] < 0.75 * max(estimate.chamfer_px.values())


def test_static_episode_keeps_its_pairing():
    """One real frame repeated: no motion, so no evidence, so offset 0."""
    estimate = estimate_depth_offset(12, lambda i: _read_colour(20), lambda i: _read_depth(20))
    assert estimate.offset == 0
    assert estimate.informative_frames == 0


def test_paired_rows_drop_the_unpaired_ends():
    colour, depth = paired_rows(5, 1)
    assert colour.tolist() == [0, 1, 2, 3] and depth.tolist() == [1, 2, 3, 4]
    colour, depth = paired_rows(5, -2)
    assert colour.tolist() == [2, 3, 4] and depth.tolist() == [0, 1, 2]


def _fetch_raw_episode(folder: Path, **meta_overrides) -> Path:
    (folder / "color").mkdir(parents=True)
    (folder / "depth").mkdir(parents=True)
    for number, (colour, depth) in enumerate(zip(COLOURS, DEPTHS, strict=True)):
        shutil.copyfile(colour, folder / "color" / f"{number:06d}.jpg")
        shutil.copyfile(depth, folder / "depth" / f"{number:06d}.png")
    meta = {"schema_version": 1, "camera": FETCH_CAMERA["camera"], "depth_scale": 0.001,
            "depth_registered_to_color": True, "fps": 10.0, **meta_overrides}
    (folder / "capture.json").write_text(json.dumps(meta))
    return folder


def _ingested_frames(tmp_path: Path, raw: Path) -> dict[str, np.ndarray]:
    report = run_stages([raw], tmp_path / "ws", ["ingest"])
    (episode,) = report.episodes
    assert episode.failed is None
    return artifacts.load_table(Path(episode.artifact("ingest")[0]) / artifacts.FRAMES_TABLE)


def test_ingest_repairs_the_pairing(tmp_path: Path, caplog):
    raw = _fetch_raw_episode(tmp_path / "raw" / "fetch")
    with caplog.at_level("WARNING"):
        frames = _ingested_frames(tmp_path, raw)
    assert "depth frame t+1 lines up with colour frame t" in caplog.text
    assert len(frames["frame_index"]) == 39
    assert frames["frame_index"].tolist() == list(range(39))
    assert [Path(p).stem for p in frames["color_path"]] == [f"{i:06d}" for i in range(39)]
    assert [Path(p).stem for p in frames["depth_path"]] == [f"{i:06d}" for i in range(1, 40)]
    assert np.allclose(frames["timestamp"], np.arange(39) / 10.0)
    assert not any((raw / "depth").glob("*.tmp")), "raw data is never modified"


def test_capture_json_offset_overrides_the_estimate(tmp_path: Path):
    raw = _fetch_raw_episode(tmp_path / "raw" / "fetch", depth_frame_offset=0)
    frames = _ingested_frames(tmp_path, raw)
    assert len(frames["frame_index"]) == 40
    assert [Path(p).stem for p in frames["depth_path"]] == [Path(p).stem for p in frames["color_path"]]


def test_an_offset_that_leaves_no_frame_is_one_clear_error(tmp_path: Path):
    raw = write_raw_episode(tmp_path / "raw" / "short", n_frames=3, depth_frame_offset=5)
    report = run_stages([raw], tmp_path / "ws", ["ingest"])
    (episode,) = report.episodes
    assert episode.failed is not None
    assert "no frame left after pairing colour with depth at offset 5" in episode.failed.reason
    assert "capture.json" in episode.failed.reason
