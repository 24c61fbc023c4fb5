"""The hand-drawn ground truth on real frames (tests/data/real_labels/) is well formed and matches its data.

These labels are what the real-capture benchmark scores arm coverage and held-object masking against,
so a broken file (a polygon outside the image, an image that is not the one that was labelled, a
held frame without its object) would silently skew every figure. How they were drawn is in
tests/data/real_labels/README.md.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

DATA = Path(__file__).resolve().parent / "data"
LABELS = DATA / "real_labels"
LABEL_FILES = sorted(p for p in LABELS.glob("*/*.json") if p.name != "camera.json")   # camera.json: the capture settings
DATASETS = ("zed_pour_bottle", "fetch_pick_plush")
KEYS = {"image", "depth", "width", "height", "arm", "object", "ignore", "held", "notes"}
REPO = Path(__file__).resolve().parents[1]


def _rasterize(polygons: list, height: int, width: int) -> np.ndarray:
    mask = np.zeros((height, width), np.uint8)
    for polygon in polygons:
        cv2.fillPoly(mask, [np.round(np.asarray(polygon, dtype=np.float64)).astype(np.int32)], 1)
    return mask.astype(bool)


def _load(path: Path) -> dict:
    return json.loads(path.read_text())


def test_enough_frames_are_labelled_in_both_sequences():
    per_dataset = {name: sum(p.parent.name == name for p in LABEL_FILES) for name in DATASETS}
    assert sum(per_dataset.values()) >= 15, per_dataset
    assert all(count >= 5 for count in per_dataset.values()), per_dataset
    held = [_load(p)["held"] for p in LABEL_FILES]
    assert any(held) and not all(held), "both frames with and without a held object are needed"


@pytest.mark.parametrize("label_path", LABEL_FILES, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_label_is_well_formed_and_matches_its_frame(label_path: Path):
    label = _load(label_path)
    assert set(label) == KEYS, f"{label_path}: keys {sorted(label)}"
    width, height = label["width"], label["height"]

    image = cv2.imread(str(DATA / label["image"]), cv2.IMREAD_COLOR)
    assert image is not None, f"{label_path}: image {label['image']} missing"
    assert image.shape[:2] == (height, width), f"{label_path}: image is {image.shape[1]}x{image.shape[0]}"
    depth = cv2.imread(str(DATA / label["depth"]), cv2.IMREAD_UNCHANGED)
    assert depth is not None, f"{label_path}: depth {label['depth']} missing"
    assert depth.dtype == np.uint16 and depth.shape == (height, width), f"{label_path}: depth {depth.dtype} {depth.shape}"
    assert Path(label["image"]).stem == Path(label["depth"]).stem == label_path.stem

    for key in ("arm", "object", "ignore"):
        for polygon in label[key]:
            points = np.asarray(polygon, dtype=np.float64)
            assert points.ndim == 2 and points.shape[1] == 2 and len(points) >= 3, f"{label_path}: {key} polygon {polygon[:3]}"
            assert (points[:, 0] >= 0).all() and (points[:, 0] <= width).all(), f"{label_path}: {key} x outside the image"
            assert (points[:, 1] >= 0).all() and (points[:, 1] <= height).all(), f"{label_path}: {key} y outside the image"

    arm = _rasterize(label["arm"], height, width)
    held_object = _rasterize(label["object"], height, width)
    assert arm.mean() > 0.005, f"{label_path}: arm covers only {arm.mean():.3%} of the image"
    assert label["held"] == bool(label["object"]), f"{label_path}: held={label['held']} but {len(label['object'])} object polygons"
    if label["held"]:
        assert held_object.mean() > 0.005, f"{label_path}: held object covers only {held_object.mean():.3%}"
        shared = (arm & held_object).sum() / min(arm.sum(), held_object.sum())
        assert shared < 0.03, f"{label_path}: arm and object overlap on {shared:.1%} of the smaller one"
    assert (depth[arm] > 0).mean() > 0.4, f"{label_path}: almost no valid depth under the arm: wrong depth file?"


def test_labelled_arm_is_in_front_of_what_surrounds_it():
    """The arm outline lines up with the depth image: inside it the scene is nearer than just outside.

    Measured per frame, so one frame whose label drifted off the arm (or whose depth file is from
    another frame) fails it. The ring starts 15 px out because both sensors blur the arm's edge in
    depth: the ZED's stereo depth spreads the arm ~30 px onto the desk, and the Fetch depth lags the
    colour image by up to ~26 px while the arm moves fast (README: per-frame figures).
    """
    for path in LABEL_FILES:
        label = _load(path)
        height, width = label["height"], label["width"]
        depth = cv2.imread(str(DATA / label["depth"]), cv2.IMREAD_UNCHANGED).astype(np.float64)
        arm = _rasterize(label["arm"], height, width).astype(np.uint8)
        excluded = _rasterize(label["object"], height, width) | _rasterize(label["ignore"], height, width)
        inner = cv2.erode(arm, np.ones((7, 7), np.uint8)).astype(bool) & ~excluded & (depth > 0)
        ring = (cv2.dilate(arm, np.ones((71, 71), np.uint8)) > 0) & (cv2.dilate(arm, np.ones((31, 31), np.uint8)) == 0)
        ring &= ~excluded & (depth > 0)
        arm_depth, ring_depth = np.median(depth[inner]), np.median(depth[ring])
        assert arm_depth < ring_depth - 40, f"{path}: arm median depth {arm_depth:.0f} mm, surroundings {ring_depth:.0f} mm"


def test_copied_sequences_carry_their_source_and_licence():
    for name in DATASETS:
        folder = DATA / name
        assert (folder / "SOURCE.txt").read_text().strip(), name
        assert "MIT" in (folder / "LICENSE_MIT.txt").read_text(), name
    calibration = json.loads((DATA / "zed_pour_bottle" / "calibration.json").read_text())
    assert "intrinsic_left" in json.dumps(calibration)
    assert "527.8869" in (DATA / "fetch_pick_plush" / "SOURCE.txt").read_text(), "fetch intrinsics candidates"


def test_overlay_script_draws_a_label(tmp_path: Path):
    label_path = next(p for p in LABEL_FILES if _load(p)["held"])
    out = tmp_path / "overlay.png"
    result = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "label_overlay.py"), str(label_path), "--out", str(out)],
        capture_output=True, text=True, check=False,
    )
    assert result.returncode == 0, result.stderr
    label = _load(label_path)
    overlay = cv2.imread(str(out), cv2.IMREAD_COLOR)
    original = cv2.imread(str(DATA / label["image"]), cv2.IMREAD_COLOR)
    assert overlay.shape == original.shape
    arm = _rasterize(label["arm"], label["height"], label["width"])
    inner = cv2.erode(arm.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    redder = (overlay[..., 2].astype(int) - overlay[..., 0]) - (original[..., 2].astype(int) - original[..., 0])
    assert np.median(redder[inner]) > 20, "arm pixels are not tinted red"
    outside = ~(cv2.dilate(arm.astype(np.uint8) | _rasterize(label["object"] + label["ignore"], label["height"], label["width"]).astype(np.uint8),
                           np.ones((5, 5), np.uint8)).astype(bool))
    outside[:40] = False                                      # the legend line
    assert np.array_equal(overlay[outside], original[outside]), "pixels outside the labels were changed"
