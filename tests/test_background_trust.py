"""One frame's mask broken on a static-camera episode: its embodiment pixels reach no other frame's
canonical view, and the frame itself is repaired from its neighbours and marked untrusted.

The break is a real one, made in the raw capture (never in an artifact): the forearm of one frame
loses its depth (a dropout, so the mask grown over depth misses it) and is painted magenta, so
that any of its pixels that the background fill took would show in another frame's view.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ved_data import artifacts
from ved_data.bench.synthetic import run_stages
from ved_data.stages.canonical import background_rows, trusted_mask_frames
from ved_data.synth import load_masks
from ved_data.synth.static_camera import write_static_camera_episode
from ved_data.synth.writer import load_pixel_truth

BROKEN = 12                                   # transport phase: the arm is well in view
MAGENTA_BGR = (255, 0, 255)


def _magenta(view_rgb: np.ndarray) -> np.ndarray:
    r, g, b = (view_rgb[..., c].astype(int) for c in range(3))
    return (r > 200) & (g < 70) & (b > 200)


def _artifact(report, stage: str):
    episode = report.episodes[0]
    assert episode.failed is None, episode.failed
    return episode.artifact(stage)[0]


@pytest.fixture(scope="module")
def broken_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("background_trust")
    folder = write_static_camera_episode(root / "raw" / "static_000")
    forearm = load_pixel_truth(folder)["forearm_mask"][BROKEN]
    assert forearm.sum() > 500, "the broken frame must show a forearm"
    color_path = folder / "color" / f"{BROKEN:06d}.png"
    depth_path = folder / "depth" / f"{BROKEN:06d}.png"
    color, depth = cv2.imread(str(color_path)), cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
    assert color is not None and depth is not None
    color[forearm] = MAGENTA_BGR
    depth[forearm] = 0
    assert cv2.imwrite(str(color_path), color) and cv2.imwrite(str(depth_path), depth)
    report = run_stages([folder], root / "ws", ["ingest", "hands", "masks", "frames", "actions", "canonical"])
    return folder, report


def test_the_broken_frame_is_repaired_and_untrusted(broken_run):
    folder, report = broken_run
    table = artifacts.load_table(_artifact(report, "masks") / artifacts.MASK_FRAMES_TABLE)
    row = int(np.flatnonzero(np.asarray(table["frame_index"]) == BROKEN)[0])
    assert not table["mask_trusted"][row] and table["mask_repaired"][row]
    assert table["mask_trusted"].sum() >= len(table["mask_trusted"]) - 4     # the others stay trusted
    # The background median never samples it (a median of enough clean frames would hide one bad
    # frame anyway; the rule does not rely on that).
    frames = artifacts.load_table(_artifact(report, "ingest") / artifacts.FRAMES_TABLE)
    trusted = trusted_mask_frames(_artifact(report, "masks"), frames["frame_index"])
    kept = np.arange(len(frames["frame_index"]))
    sampled = np.asarray(frames["frame_index"])[background_rows(kept, trusted)]
    assert BROKEN not in sampled and len(sampled) >= 5
    masks = artifacts.load_masks(_artifact(report, "masks") / artifacts.MASKS_FILE)
    forearm = load_pixel_truth(folder)["forearm_mask"][BROKEN]
    assert masks[row][forearm].mean() > 0.8          # the repair covers the forearm its own mask missed


def test_no_pixel_of_the_broken_frame_reaches_another_frames_view(broken_run):
    folder, report = broken_run
    truth = load_masks(folder)
    views = artifacts.ViewSequence(_artifact(report, "canonical") / artifacts.VIEWS_FILE)
    checked = 0
    for k in range(len(views)):
        frame = int(views.frame_index[k])
        if frame == BROKEN:
            continue
        view = views[k]
        filled = truth[frame]                          # where this frame's view had to be filled in
        assert not _magenta(view).any(), f"frame {frame}: the broken frame's forearm leaked into its view"
        checked += int(filled.any())
    assert checked >= 10
