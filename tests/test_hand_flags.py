"""Frames with no hand, with two hands, and with no depth at the hand are flagged, shown by
`ved-data status`, and the episode still completes.

The episode is a copy of an example episode with three frames edited using the generator's
ground-truth mask (the pipeline itself never reads it): the hand inpainted away, a mirrored second
hand pasted in, and the depth zeroed under the hand.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import EXAMPLE_RAW
from ved_data import api, artifacts
from ved_data.bench.synthetic import load_ground_truth
from ved_data.perception.landmarks import FrameFlag

NO_HAND, TWO_HANDS, NO_DEPTH = 6, 12, 18


def _edit_episode(source: Path, target: Path) -> None:
    shutil.copytree(source, target, ignore=shutil.ignore_patterns("ground_truth"))
    truth = load_ground_truth(source)
    color_files = sorted((target / "color").iterdir())
    kernel = np.ones((15, 15), np.uint8)

    frame = cv2.imread(str(color_files[NO_HAND]))
    hand = cv2.dilate(truth.mask[NO_HAND].astype(np.uint8), kernel)
    cv2.imwrite(str(color_files[NO_HAND]), cv2.inpaint(frame, hand, 9, cv2.INPAINT_TELEA))

    frame = cv2.imread(str(color_files[TWO_HANDS]))
    mirrored, mirrored_mask = frame[:, ::-1], truth.mask[TWO_HANDS][:, ::-1]
    paste = mirrored_mask & ~truth.mask[TWO_HANDS]
    frame[paste] = mirrored[paste]
    cv2.imwrite(str(color_files[TWO_HANDS]), frame)

    depth_file = sorted((target / "depth").iterdir())[NO_DEPTH]
    depth = cv2.imread(str(depth_file), cv2.IMREAD_UNCHANGED)
    depth[cv2.dilate(truth.mask[NO_DEPTH].astype(np.uint8), kernel).astype(bool)] = 0
    cv2.imwrite(str(depth_file), depth)


@pytest.fixture(scope="module")
def flagged(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("flags")
    _edit_episode(EXAMPLE_RAW / "episode_001", root / "raw" / "edited")
    report = api.ingest(root / "raw", "pour_balls", root / "ws")
    return {"root": root, "report": report}


def test_each_problem_frame_gets_its_flag(flagged: dict) -> None:
    episode = flagged["report"].episodes[0]
    table = artifacts.load_table(episode.artifact("hands")[0] / artifacts.LANDMARKS_TABLE)
    flags = table["flag"].astype(int)
    assert flags[NO_HAND] & FrameFlag.NO_HAND and not table["valid"][NO_HAND]
    assert np.isnan(table["landmarks_px"][NO_HAND]).all(), "a missed frame is never invented"
    assert flags[TWO_HANDS] & FrameFlag.TWO_HANDS and table["num_hands"][TWO_HANDS] == 2
    assert flags[NO_DEPTH] & FrameFlag.DEPTH_MISSING and not table["valid"][NO_DEPTH]


def test_episode_still_completes_and_status_names_the_flags(flagged: dict) -> None:
    episode = flagged["report"].episodes[0]
    assert episode.failed is None
    actions = artifacts.load_table(episode.artifact("actions")[0] / artifacts.ACTIONS_TABLE)
    assert actions["kept"][NO_HAND] and actions["filled"][NO_HAND], "a short gap is filled and flagged"
    rows = {row.stage: row for row in api.status(flagged["root"] / "ws")}
    assert rows["hands"].state == "done"
    for reason in ("flagged_no_hand=1", "flagged_two_hands=1", "flagged_depth_missing=1"):
        assert reason in rows["hands"].detail, rows["hands"].detail
