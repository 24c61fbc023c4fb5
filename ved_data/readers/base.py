"""The one small protocol every capture reader speaks: calibration once, then frames one by one.

A reader opens one recording (an episode) of some format and yields `Frame`s in time order,
depth already registered to colour, so that whatever reads them (the converter that writes the
project's own raw layout, a test) never learns the format. Readers stream: they hold at most a
few frames (those waiting for their partner stream), never the recording.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Protocol

import numpy as np

from ved_data.capture import CameraModel
from ved_data.errors import CaptureError

#: Colour and depth of one frame are paired when their timestamps differ by at most this (seconds):
#: a third of a frame at 30 fps, far below the 33 ms between frames, above sensor trigger offsets.
DEFAULT_PAIR_TOLERANCE_S = 0.010


@dataclass
class StreamCalibration:
    """What `capture.json` needs of a recording, read once from its calibration.

    A reader may complete it while streaming (a ROS bag's frame rate, a RealSense file's drop
    counts): the converter writes `capture.json` from it after the last frame.
    """

    camera: CameraModel
    depth_scale: float
    fps: float
    extra: dict = field(default_factory=dict)  # format-specific provenance written to capture.json (serial, topics, ...)


@dataclass
class Frame:
    """One RGB-D frame: colour as RGB uint8 or as the JPEG bytes the camera wrote, depth registered to colour.

    `color_jpeg` lets a reader hand over an MJPG camera's bytes untouched (no re-encoding loss,
    no decode), the converter writes them as `.jpg`.
    """

    timestamp: float
    depth: np.ndarray  # (H, W) uint16, `depth_scale` metres per unit, registered to colour
    color: np.ndarray | None = None  # (H, W, 3) uint8 RGB
    color_jpeg: bytes | None = None

    def rgb(self) -> np.ndarray:
        if self.color is not None:
            return self.color
        import cv2

        image = cv2.imdecode(np.frombuffer(self.color_jpeg or b"", np.uint8), cv2.IMREAD_COLOR)
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


@dataclass
class ExtraStream:
    """One extra calibrated camera of a multi-camera recording, as a reader hands it to the converter:
    its name, calibration, `T_ref_camera` (4x4, its points into the reference camera's frame) and its
    frames, whose timestamps are on the reference camera's clock (the same origin as its frames)."""

    name: str
    calibration: StreamCalibration
    T_ref_camera: list[list[float]]
    frames: Callable[[], Iterator[Frame]]


@dataclass(frozen=True)
class CameraSelection:
    """How a recording with several cameras is read: each camera as its own episode (the default), or
    all of them as one multi-camera episode (`fuse`) whose reference camera is `reference` (default:
    the first in sorted order)."""

    fuse: bool = False
    reference: str | None = None

    def as_options(self) -> dict:
        return {"fuse_cameras": True, "reference_camera": self.reference} if self.fuse else {}


class CaptureReader(Protocol):
    """One recording, opened. `calibration` is cheap; `frames` streams and may raise `CaptureError`."""

    source: Path
    name: str  # the episode's name in the raw layout

    def calibration(self) -> StreamCalibration: ...

    def frames(self) -> Iterator[Frame]: ...

    # Optional, for multi-camera readers: `def extra_cameras(self) -> list[ExtraStream]` (the converter
    # writes them under cameras/<name>/ and lists them in capture.json).


class StreamPairer:
    """Pair colour and depth messages that arrive interleaved in time order, holding only the few unpaired.

    A message is paired with the oldest waiting message of the other stream whose stamp is within
    `tolerance`; waiting messages that fall further behind than `tolerance` can no longer be
    paired and are dropped (counted in `unpaired`, which the reader reports). Memory stays at the
    handful of messages in the skew between the two streams, however long the recording.
    """

    def __init__(self, tolerance: float):
        self.tolerance = tolerance
        self.waiting: dict[str, deque] = {"color": deque(), "depth": deque()}
        self.unpaired = {"color": 0, "depth": 0}

    def push(self, kind: str, stamp: float, payload: object) -> tuple[float, object, object] | None:
        """Add one message; returns (colour stamp, colour payload, depth payload) when it completes a pair."""
        other = "depth" if kind == "color" else "color"
        queue = self.waiting[other]
        while queue and queue[0][0] < stamp - self.tolerance:
            queue.popleft()
            self.unpaired[other] += 1
        if queue and abs(queue[0][0] - stamp) <= self.tolerance:
            other_stamp, other_payload = queue.popleft()
            if kind == "color":
                return stamp, payload, other_payload
            return other_stamp, other_payload, payload
        self.waiting[kind].append((stamp, payload))
        return None

    def finish(self) -> dict[str, int]:
        """Count what is still waiting as unpaired; returns the counts per stream."""
        for kind, queue in self.waiting.items():
            self.unpaired[kind] += len(queue)
            queue.clear()
        return dict(self.unpaired)


def require(condition: bool, problem: str, path: Path, frame: int | None = None) -> None:
    """Raise the reader's one clear error (file, frame, problem) unless `condition` holds."""
    if not condition:
        raise CaptureError(problem, path=path, frame=frame)
