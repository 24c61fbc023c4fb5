"""Embodiment masks on real sensor frames, through the real stages (MediaPipe, lifting, masks).

The frames and their hand-drawn outlines live in tests/data (see tests/data/real_labels/README.md).
`ved-data bench real` reports the full figures; these tests pin the behaviour that must not regress.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from ved_data import artifacts
from ved_data.bench.real import DEFAULT_LABELS, labelled_rows, score_sequence, write_raw_episode
from ved_data.bench.synthetic import run_stages
from ved_data.perception.real_labels import load_labelled_sequence

ZED = DEFAULT_LABELS / "zed_pour_bottle"
HELD_FRAME = "1740349025"          # the bottle in the hand, lifted


def _artifact(report, episode: str, stage: str) -> Path:
    episode_report = next(e for e in report.episodes if e.episode == episode)
    assert episode_report.failed is None, episode_report.failed
    return episode_report.artifact(stage)[0]


@pytest.fixture(scope="module")
def zed_sequence():
    return load_labelled_sequence(ZED, DEFAULT_LABELS.parent)


def test_zed_masks_cover_the_arm_and_keep_the_bottle(zed_sequence, tmp_path):
    folder = write_raw_episode(zed_sequence, tmp_path / "raw" / "zed")
    report = run_stages([folder], tmp_path / "ws", ["ingest", "hands", "masks"])
    masks = artifacts.load_masks(_artifact(report, "zed", "masks") / artifacts.MASKS_FILE)
    rows = labelled_rows(zed_sequence, artifacts.load_table(_artifact(report, "zed", "ingest") / artifacts.FRAMES_TABLE))
    assert rows == list(range(12))
    coverage, object_masked = score_sequence(zed_sequence, masks, rows)
    # Main before the traced arm and the skin test: coverage median 0.58, bottle masked median 0.18.
    assert np.median(coverage) >= 0.9
    assert np.median(object_masked) <= 0.1
    assert max(object_masked) <= 0.25


def test_fetch_fast_frames_follow_the_arm_once_depth_is_paired(tmp_path):
    """The Fetch recording stores depth a frame late; while the arm moves fast (000025-000030) the
    stored pairing put the mask a frame's motion away from the arm (coverage 0.0-0.2, plush masked
    0.17-0.19). Ingest re-pairs it; the whole 40-frame sequence runs as a user's would."""
    sequence = load_labelled_sequence(DEFAULT_LABELS / "fetch_pick_plush", DEFAULT_LABELS.parent)
    folder = write_raw_episode(sequence, tmp_path / "raw" / "fetch")
    report = run_stages([folder], tmp_path / "ws", ["ingest", "hands", "masks"])
    masks = artifacts.load_masks(_artifact(report, "fetch", "masks") / artifacts.MASKS_FILE)
    rows = labelled_rows(sequence, artifacts.load_table(_artifact(report, "fetch", "ingest") / artifacts.FRAMES_TABLE))
    assert rows[-1] is None, "the last colour frame has no depth partner and is dropped"
    fast = [i for i, frame in enumerate(sequence.frames) if frame.name in {"000025", "000027", "000030"}]
    for i in fast:
        frame, mask = sequence.frames[i], masks[rows[i]]
        assert mask[frame.arm].mean() >= 0.9, frame.name
        assert mask[frame.held_object].mean() <= 0.05, frame.name


@pytest.mark.parametrize("noise", [False, True], ids=["exact", "with_pixel_noise"])
def test_one_real_frame_repeated_gives_the_same_mask_and_cloud_every_frame(zed_sequence, tmp_path, noise):
    """Identical input, identical output: a real 720p frame twelve times as a 30 fps episode.

    Exact repeats (a recorder duplicating frames) must give identical clouds. With +-1 grey-level
    noise per frame MediaPipe tracks afresh every frame: masks must still agree within 2 % and no
    frame may be dropped or distrusted."""
    frame = next(f for f in zed_sequence.frames if f.name == HELD_FRAME)
    folder = tmp_path / "raw" / "repeated"
    (folder / "color").mkdir(parents=True)
    (folder / "depth").mkdir(parents=True)
    colour = cv2.imread(str(frame.image))
    rng = np.random.default_rng(0)
    for number in range(12):
        image = colour
        if noise:
            image = np.clip(colour.astype(np.int16) + rng.integers(-1, 2, colour.shape), 0, 255).astype(np.uint8)
        assert cv2.imwrite(str(folder / "color" / f"{number:06d}.png"), image)
        shutil.copyfile(frame.depth, folder / "depth" / f"{number:06d}.png")
    meta = {"schema_version": 1, "camera": zed_sequence.camera["camera"], "depth_scale": 0.001,
            "depth_registered_to_color": True, "fps": 30.0}
    (folder / "capture.json").write_text(json.dumps(meta))
    report = run_stages([folder], tmp_path / "ws", ["ingest", "hands", "masks", "frames", "actions", "canonical"])

    hands = artifacts.load_table(_artifact(report, "repeated", "hands") / artifacts.LANDMARKS_TABLE)
    assert np.asarray(hands["valid"]).all(), hands["flag"]
    masks_dir = _artifact(report, "repeated", "masks")
    areas = artifacts.load_masks(masks_dir / artifacts.MASKS_FILE).reshape(12, -1).sum(axis=1)
    assert areas.min() > 0
    assert (areas.max() - areas.min()) / areas.mean() <= 0.02, areas
    assert artifacts.load_table(masks_dir / artifacts.MASK_FRAMES_TABLE)["mask_trusted"].all()
    clouds = artifacts.CloudSequence(_artifact(report, "repeated", "canonical") / artifacts.CLOUDS_FILE)
    sizes = np.array([len(clouds[t][0]) for t in range(len(clouds))])
    assert len(sizes) == 12
    if noise:
        assert (sizes.max() - sizes.min()) / sizes.mean() <= 0.01, sizes
    else:
        assert len(set(sizes.tolist())) == 1, sizes
