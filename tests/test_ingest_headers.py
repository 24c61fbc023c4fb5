"""Ingest checks frames from their headers: the same errors as decoding them, without decoding."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import write_raw_episode
from ved_data.capture import open_episode, validate_frames
from ved_data.errors import CaptureError
from ved_data.stages.ingest import png_header, validate_frame_headers


def _both_errors(folder: Path) -> tuple[CaptureError, CaptureError]:
    """(header check's error, full decode's error) on the same episode."""
    with pytest.raises(CaptureError) as from_headers:
        validate_frame_headers(open_episode(folder))
    with pytest.raises(CaptureError) as from_pixels:
        validate_frames(open_episode(folder))
    return from_headers.value, from_pixels.value


def test_a_valid_episode_passes_and_headers_give_sizes(tmp_path: Path) -> None:
    folder = write_raw_episode(tmp_path / "ep")
    validate_frame_headers(open_episode(folder))
    assert png_header(folder / "color" / "000000.png") == (64, 48, 8, 3)
    assert png_header(folder / "depth" / "000000.png") == (64, 48, 16, 1)


@pytest.mark.parametrize(
    ("sub", "image", "message"),
    [
        ("color", b"not a png at all", "cannot be read"),
        ("depth", b"\x89PNG\r\n\x1a\n", "cannot be read"),
        ("depth", np.full((48, 64), 60, np.uint8), "single-channel uint16, got uint8 with 1 channel"),
        ("depth", np.full((48, 64, 3), 600, np.uint16), "single-channel uint16, got uint16 with 3 channel"),
        ("color", np.full((48, 64, 3), 600, np.uint16), "must be 8-bit"),
        ("depth", np.full((24, 32), 600, np.uint16), "depth is 32x24 but colour is 64x48"),
        ("color", np.zeros((24, 32, 3), np.uint8), "colour is 32x24 but capture.json says 64x48"),
    ],
)
def test_bad_frames_fail_as_the_full_decode_does(tmp_path: Path, sub: str, image, message: str) -> None:
    folder = write_raw_episode(tmp_path / "ep")
    path = folder / sub / "000001.png"
    if isinstance(image, bytes):
        path.write_bytes(image)
    else:
        cv2.imwrite(str(path), image)
    from_headers, from_pixels = _both_errors(folder)
    assert message in str(from_headers) and message in str(from_pixels)
    assert from_headers.frame == from_pixels.frame == 1 and from_headers.path == from_pixels.path == path
