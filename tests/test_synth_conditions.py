"""Tests of the hard real-capture conditions of the synthetic generator (ved_data.synth.conditions),
their per-pixel ground truth, the static-camera test episode and the bench's grouping of them."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest

from ved_data.bench.hands import _group, _share_inside
from ved_data.bench.synthetic import load_ground_truth
from ved_data.synth import SynthEpisodeConfig, load_masks, render_episode, write_episode
from ved_data.synth import conditions as cond
from ved_data.synth.conditions import CONDITION_NAMES, Conditions, silhouette_band
from ved_data.synth.episode import PHASE_GRASP, PHASE_TRANSPORT
from ved_data.synth.static_camera import CACHE_DIR_ENV, static_camera_config, write_static_camera_episode
from ved_data.synth.writer import PIXELS_FILE, depth_to_units, load_pixel_truth

REPO = Path(__file__).resolve().parents[1]
SMALL = dict(width=160, height=120, fx=150.0, fy=150.0)
# Frames of the approach (hand over the table), the grasp and the transport of a 12-frame episode.
LOOK_FRAMES = [3, 5, 7]


def _label(mask: np.ndarray) -> np.ndarray:
    """4-connected component labels of a bool image (0 = background)."""
    return cv2.connectedComponents(mask.astype(np.uint8), connectivity=4)[1]


def _render(names: tuple[str, ...] = (), seed: int = 4, frames: list[int] = LOOK_FRAMES):
    config = SynthEpisodeConfig(seed=seed, n_frames=12, conditions=Conditions.from_names(names), **SMALL)
    return render_episode(config, frames=frames)


@pytest.fixture(scope="module")
def plain():
    return _render()


# The generator's floating-point functions (NumPy's SIMD sin/exp/sqrt) round differently on CPUs
# with other vector units: re-rendered on an AVX-512 machine, 16 of the example frame's 307,200 depth
# pixels differ by one unit and the JPEG re-encoding of the colour moves a few pixels by a few levels.
# What must hold is the same render up to that noise, not the same bytes.
MAX_DEPTH_UNITS_CHANGED = 0.001   # share of depth pixels that may differ, by one unit at most
MAX_COLOUR_MEAN_ABS_LEVELS = 0.1  # mean |difference| of the decoded colour, in 8-bit levels


def test_default_config_still_renders_the_bundled_example():
    spec = importlib.util.spec_from_file_location("generate_example", REPO / "examples" / "generate_example.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    seed, n_frames, occlusion = example.EXAMPLE_EPISODES[0]
    config = SynthEpisodeConfig(seed=seed, n_frames=n_frames, fps=10.0, occlusion=occlusion,
                                depth_noise=example.EXAMPLE_DEPTH_NOISE, depth_noise_model=example.EXAMPLE_NOISE_MODEL)
    frames = [0, 17]
    episode = render_episode(config, frames=frames)
    folder = REPO / "examples" / "raw" / "episode_000"
    for t, frame in enumerate(frames):
        ok, color = cv2.imencode(".jpg", episode.color[t][:, :, ::-1], [
            cv2.IMWRITE_JPEG_QUALITY, example.EXAMPLE_JPEG_QUALITY, cv2.IMWRITE_JPEG_OPTIMIZE, 1])
        ok2, depth = cv2.imencode(".png", depth_to_units(episode.depth_m[t]), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        assert ok and ok2
        stored_colour = cv2.imread(str(folder / "color" / f"{frame:06d}.jpg")).astype(np.int16)
        colour_change = np.abs(cv2.imdecode(color, cv2.IMREAD_COLOR).astype(np.int16) - stored_colour)
        assert colour_change.mean() <= MAX_COLOUR_MEAN_ABS_LEVELS, frame
        stored_depth = cv2.imread(str(folder / "depth" / f"{frame:06d}.png"), cv2.IMREAD_UNCHANGED).astype(np.int32)
        depth_change = np.abs(cv2.imdecode(depth, cv2.IMREAD_UNCHANGED).astype(np.int32) - stored_depth)
        assert depth_change.max() <= 1 and (depth_change > 0).mean() <= MAX_DEPTH_UNITS_CHANGED, frame
    assert np.array_equal(load_masks(folder)[frames], episode.mask)
    with np.load(folder / "ground_truth" / "ground_truth.npz") as truth:
        for name in ("keypoints_cam", "tip_surface_cam", "T_cam_gripper", "phase", "timestamps"):
            assert np.array_equal(truth[name][frames], getattr(episode, name)), name
    assert not (folder / "ground_truth" / PIXELS_FILE).exists()


def test_rendering_chosen_frames_gives_those_frames_of_the_whole_episode():
    config = SynthEpisodeConfig(seed=4, n_frames=12, **SMALL)
    whole = render_episode(config)
    some = render_episode(config, frames=[7, 2])
    for name in ("color", "depth_m", "mask", "object_mask", "keypoints_cam", "phase"):
        assert np.array_equal(getattr(some, name), getattr(whole, name)[[7, 2]]), name
    with pytest.raises(ValueError, match="frames"):
        render_episode(config, frames=[12])


def test_unknown_condition_names_are_rejected():
    with pytest.raises(ValueError, match="unknown condition"):
        Conditions.from_names(["detached_forarm"])
    assert Conditions.from_names(CONDITION_NAMES).active == CONDITION_NAMES


def test_object_and_forearm_truth_are_consistent_with_the_mask(plain):
    assert not (plain.object_mask & plain.mask).any()
    assert (plain.forearm_mask <= plain.mask).all()
    assert plain.forearm_mask.sum() > 0.2 * plain.mask.sum()
    assert plain.object_mask.sum(axis=(1, 2)).min() >= 10
    # Without depth noise the depth is exact: no invalid or flying pixel anywhere.
    assert not plain.invalid_depth.any() and not plain.flying_depth.any()


def test_silhouette_band_changes_only_depth_along_the_forearm_silhouette(plain):
    band_ep = _render(("silhouette_band",))
    assert np.array_equal(band_ep.color, plain.color) and np.array_equal(band_ep.mask, plain.mask)
    changed = band_ep.depth_m != plain.depth_m
    assert changed.sum() > 50
    flagged = band_ep.invalid_depth | band_ep.flying_depth
    # Flagged = changed, but for mixed readings that happen to land within 1 cm of the surface.
    assert (flagged <= changed).all() and flagged.sum() > 0.8 * changed.sum()
    inside = cond.scaled_px(cond.SILHOUETTE_BAND_INSIDE_PX, SMALL["width"])
    outside = cond.scaled_px(cond.SILHOUETTE_BAND_OUTSIDE_PX, SMALL["width"])
    for t in range(len(LOOK_FRAMES)):
        band, _, _ = silhouette_band(plain.mask[t], plain.forearm_mask[t], inside, outside)
        assert (changed[t] <= band).all()
        # The band reaches into the forearm, not into the hand.
        hand = plain.mask[t] & ~plain.forearm_mask[t]
        assert not (changed[t] & hand).any()
    assert band_ep.invalid_depth.sum() > 0.2 * changed.sum() and band_ep.flying_depth.sum() > 0.2 * changed.sum()


def test_detached_forearm_is_not_depth_connected_to_the_hand(plain):
    ep = _render(("detached_forearm",))
    assert np.array_equal(ep.mask, plain.mask)
    for t in range(len(LOOK_FRAMES)):
        with_depth = ep.mask[t] & (ep.depth_m[t] > 0)
        labels = _label(with_depth)
        hand = ep.mask[t] & ~ep.forearm_mask[t] & with_depth
        hand_labels = set(np.unique(labels[hand])) - {0}
        near_hand = cv2.dilate(hand.astype(np.uint8), np.ones((17, 17), np.uint8)).astype(bool)
        far_arm = ep.forearm_mask[t] & with_depth & ~near_hand
        far_labels = set(np.unique(labels[far_arm])) - {0}
        assert far_labels and not (hand_labels & far_labels), t
        plain_labels = _label(plain.mask[t] & (plain.depth_m[t] > 0))
        assert len(np.unique(plain_labels[plain.mask[t]])) == 1  # plain: one connected arm
    # The sleeve has another colour than the skin; the hand's own colours are unchanged.
    hand = plain.mask & ~plain.forearm_mask
    assert np.abs(ep.color[ep.forearm_mask].astype(float).mean(0) - plain.color[plain.forearm_mask].mean(0)).max() > 30
    assert np.abs(ep.color[hand].astype(int) - plain.color[hand]).max() <= 1


def test_small_held_object_is_a_small_foam_block_that_the_fingers_hold(plain):
    ep = render_episode(SynthEpisodeConfig(seed=4, n_frames=12, conditions=Conditions(small_held_object=True), **SMALL))
    assert ep.object_kind == "box"
    assert cond.SMALL_OBJECT_WIDTH_RANGE[0] <= ep.object_size[0] <= cond.SMALL_OBJECT_WIDTH_RANGE[1]
    held = np.isin(ep.phase, [PHASE_GRASP, PHASE_TRANSPORT])
    assert ep.object_mask[held].sum() > 0 and ep.object_mask[~held].sum() > 0
    transport = np.flatnonzero(ep.phase == PHASE_TRANSPORT)
    assert ep.gripper_width[transport].max() < ep.object_size[0] + 0.02  # the pinch closes on it
    moved = np.linalg.norm(ep.T_cam_object[transport[-1], :3, 3] - ep.T_cam_object[0, :3, 3])
    assert moved > 0.05  # and carries it


def test_overexposed_skin_is_near_white_against_a_white_wall(plain):
    ep = _render(("overexposed",))
    skin, skin_plain = ep.color[ep.mask].astype(float), plain.color[plain.mask].astype(float)
    assert skin.mean() > skin_plain.mean() + 25
    assert (skin.min(axis=1) > 200).mean() > 0.3  # a large share of the arm is near-white
    assert np.array_equal(ep.depth_m, plain.depth_m)


def test_arm_from_border_starts_out_of_view_and_crosses_the_border():
    ep = render_episode(SynthEpisodeConfig(seed=4, n_frames=12, occlusion=True,
                                           conditions=Conditions(arm_from_border=True), **SMALL))
    assert ep.mask[0].sum() < 0.002 * ep.mask[0].size
    for t in np.flatnonzero(ep.phase >= PHASE_GRASP):
        m = ep.mask[t]
        assert m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any(), t


def test_pixel_truth_is_written_for_condition_episodes_only(plain, tmp_path):
    write_episode(plain, tmp_path / "plain")
    assert not (tmp_path / "plain" / "ground_truth" / PIXELS_FILE).exists()
    assert load_pixel_truth(tmp_path / "plain") is None
    ep = _render(("silhouette_band", "small_held_object"))
    write_episode(ep, tmp_path / "hard")
    truth = load_pixel_truth(tmp_path / "hard")
    assert truth["conditions"] == ("small_held_object", "silhouette_band")
    for name in ("object_mask", "forearm_mask", "invalid_depth", "flying_depth"):
        assert np.array_equal(truth[name], getattr(ep, name)), name
    assert "pixels.npz" in (tmp_path / "hard" / "ground_truth" / "README.txt").read_text()
    write_episode(plain, tmp_path / "plain_truth", pixel_truth=True)
    # The benchmark groups episodes by what their ground truth says.
    assert _group(load_ground_truth(tmp_path / "plain_truth")) == "plain"
    assert _group(load_ground_truth(tmp_path / "plain")) == "example"
    assert _group(load_ground_truth(tmp_path / "hard")) == "small_held_object+silhouette_band"


def test_share_inside_counts_truth_pixels_under_the_prediction():
    truth = np.zeros((2, 4, 4), bool)
    truth[:, :2] = True
    predicted = np.zeros_like(truth)
    predicted[0] = True
    predicted[1, 0] = True
    np.testing.assert_allclose(_share_inside(predicted, truth, np.array([0, 1])), [1.0, 0.5])


def test_static_camera_episode_is_cached_and_copied(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "cache"))
    config = static_camera_config(n_frames=12, width=160, height=120)
    first = write_static_camera_episode(tmp_path / "a", config)
    second = write_static_camera_episode(tmp_path / "b", config)
    files = sorted(p.relative_to(first) for p in first.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(second) for p in second.rglob("*") if p.is_file())
    assert all((first / f).read_bytes() == (second / f).read_bytes() for f in files)
    assert len(list((tmp_path / "cache").iterdir())) == 1
    masks = load_masks(first)
    assert masks[0].sum() == 0  # the hand is still out of view
    truth = load_pixel_truth(first)
    assert "arm_from_border" in truth["conditions"] and truth["object_mask"].any(axis=(1, 2)).all()
    with pytest.raises(FileExistsError):
        write_static_camera_episode(tmp_path / "a", config)


def test_default_static_camera_episode_enters_from_the_border():
    config = static_camera_config()
    assert (config.width, config.height) == (320, 240) and 20 <= config.n_frames <= 30
    ep = render_episode(config, frames=[0, 1, 12])
    assert ep.mask[0].sum() == 0 and ep.mask[1].sum() == 0
    assert ep.mask[2][0].any()  # the arm leaves the image at its top border
    assert ep.object_mask[2].sum() > 0 and ep.phase[2] >= PHASE_GRASP
