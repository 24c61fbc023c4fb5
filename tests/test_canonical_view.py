"""The canonical view's background and the streamed artifacts the canonical stage writes."""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from ved_data import artifacts
from ved_data.canonical_view import episode_background, fill_embodiment, masked_median
from ved_data.perception.masks import encode_masks
from ved_data.stages.canonical import background_rows, trusted_mask_frames


def _nanmedian(frames: np.ndarray, masks: np.ndarray) -> np.ndarray:
    stack = frames.astype(np.float32)
    stack[masks] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nan_to_num(np.nanmedian(stack, axis=0), nan=0.0)


@pytest.mark.parametrize("count", [1, 2, 5, 8])
def test_masked_median_equals_nanmedian_over_the_unmasked_samples(count: int) -> None:
    rng = np.random.default_rng(count)
    colors = rng.integers(0, 256, (count, 12, 17, 3)).astype(np.uint8)
    depths = rng.random((count, 12, 17)).astype(np.float32)
    masks = rng.random((count, 12, 17)) < 0.4
    median, seen = masked_median(colors, masks)
    np.testing.assert_array_equal(median, _nanmedian(colors, masks))
    np.testing.assert_array_equal(seen, ~masks.all(axis=0))
    np.testing.assert_array_equal(masked_median(depths, masks)[0], _nanmedian(depths, masks))


def test_an_untrusted_frame_gives_no_pixel_to_the_background() -> None:
    """A frame whose mask missed the hand (hand colour outside its mask) must not leak into the fill."""
    background = np.full((3, 8, 8, 3), 100, dtype=np.uint8)
    masks = np.zeros((3, 8, 8), dtype=bool)
    background[1, 2:5, 2:5] = (250, 10, 10)  # the hand, left unmasked in frame 1
    trusted = np.array([True, False, True])
    median, seen = masked_median(background, masks, trusted)
    assert np.all(median == 100) and seen.all()
    assert np.any(masked_median(background[:2], masks[:2])[0] != 100)  # trusted, it would have leaked


def test_pixels_no_trusted_frame_saw_are_inpainted() -> None:
    colors = np.full((2, 20, 20, 3), 80, dtype=np.uint8)
    masks = np.zeros((2, 20, 20), dtype=bool)
    masks[:, 5:9, 5:9] = True  # covered in every frame
    colors[:, 5:9, 5:9] = (255, 0, 0)
    background, seen = episode_background(colors, masks, np.array([True, True]))
    assert not seen[5:9, 5:9].any() and seen[0, 0]
    filled = fill_embodiment(colors[0], masks[0], background, seen)
    assert np.abs(filled[5:9, 5:9].astype(int) - 80).max() <= 2  # inpainted from the surrounding 80s
    _, none_seen = episode_background(colors, np.zeros_like(masks), np.array([False, False]))
    assert not none_seen.any()


def test_trusted_flags_come_from_the_masks_artifact_when_present(tmp_path: Path) -> None:
    frame_index = np.arange(5)
    assert trusted_mask_frames(tmp_path, frame_index).all()
    artifacts.write_table(tmp_path / artifacts.MASK_FRAMES_TABLE,
                          {"frame_index": frame_index[::-1].copy(), "mask_trusted": np.array([True, False, True, True, False])})
    np.testing.assert_array_equal(trusted_mask_frames(tmp_path, frame_index), [False, True, True, False, True])
    rows = background_rows(np.array([0, 1, 2, 3, 4]), trusted_mask_frames(tmp_path, frame_index))
    np.testing.assert_array_equal(rows, [1, 2, 4])


@pytest.mark.parametrize("shape", [(5, 6, 7), (3, 16, 8)])
def test_streamed_masks_equal_the_whole_decode(tmp_path: Path, shape) -> None:
    masks = np.random.default_rng(0).random(shape) < 0.3  # 6*7 bits: frames straddle byte boundaries
    path = tmp_path / "masks.bin"
    path.write_bytes(encode_masks(masks))
    streamed = np.stack(list(artifacts.iter_masks(path)))
    np.testing.assert_array_equal(streamed, masks)


def test_clouds_are_written_frame_by_frame_and_read_back(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    clouds = [rng.random((n, 6)).astype(np.float32) for n in (4, 0, 7)]
    labels = [np.full(len(c), i, dtype=np.uint8) for i, c in enumerate(clouds)]
    artifacts.write_clouds(tmp_path / "clouds", np.array([3, 5, 9]), clouds, labels)
    sequence = artifacts.CloudSequence(tmp_path / "clouds")
    assert len(sequence) == 3 and list(sequence.frame_index) == [3, 5, 9]
    for t in range(3):
        points, label = sequence[t]
        np.testing.assert_array_equal(points, clouds[t])
        np.testing.assert_array_equal(label, labels[t])


def test_views_are_stored_as_patches_over_the_raw_frames(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    raw = rng.integers(0, 256, (2, 30, 40, 3)).astype(np.uint8)
    raw_depth = rng.integers(300, 1200, (2, 30, 40)).astype(np.uint16)
    paths = []
    for t in range(2):
        color_path, depth_path = tmp_path / f"c{t}.png", tmp_path / f"d{t}.png"
        cv2.imwrite(str(color_path), cv2.cvtColor(raw[t], cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(depth_path), raw_depth[t])
        paths.append((color_path, depth_path))
    views = raw.copy()
    views[0, 3:9, 10:20] = 0  # frame 0 changed in a box; frame 1 unchanged
    depth_m = raw_depth.astype(np.float32) * np.float32(0.001)
    depth_views = artifacts.depth_to_mm(depth_m[0]), artifacts.depth_to_mm(depth_m[1])
    depth_views[1][0, 0] = 7
    with artifacts.ViewWriter(tmp_path / "views", 0.001, with_depth=True) as writer:
        for t in range(2):
            writer.add(t, *paths[t], views[t], raw[t], depth_views[t], artifacts.depth_to_mm(depth_m[t]))
    stored = artifacts.ViewSequence(tmp_path / "views")
    assert len(stored) == 2 and stored.has_depth
    assert (tmp_path / "views" / "patches.u8").stat().st_size == 6 * 10 * 3
    for t in range(2):
        np.testing.assert_array_equal(stored[t], views[t])
        np.testing.assert_array_equal(stored.depth_mm(t), depth_views[t])
    with artifacts.ViewWriter(tmp_path / "rgb_only", 0.001, with_depth=False) as writer:
        writer.add(0, *paths[0], views[0], raw[0])
    with pytest.raises(Exception, match="with-depth"):
        artifacts.ViewSequence(tmp_path / "rgb_only").depth_mm(0)
