"""Per-frame hand landmarks over an episode with MediaPipe's Tasks ``HandLandmarker``.

Why: everything downstream (gripper frame, actions, CER) starts from 21 hand landmarks per frame.
This module runs the detector in VIDEO mode (it tracks between frames, which is faster and
steadier than detecting every frame afresh): a one-hand landmarker tracks the acting hand and a
two-hand one looks for a second hand now and then (``HandLandmarkerConfig.second_hand_check_frames``,
``_VideoHands``); it picks the *acting* hand when two are seen, and reports every frame it could
not fill with a reason code instead of inventing values.

Conventions kept here:

- **Handedness.** ``"right"`` always means the person's real right hand. The legacy
  ``mediapipe.solutions.hands`` API documents that it assumes a mirrored (selfie) image, and
  the Tasks API labels the other way round on the same images (see
  ``tests/data/hands_rgb/DETECTIONS.md``). Measured here (mediapipe 1.2.3 with the 0.10.21 models), the
  Tasks label agrees with the *geometric* chirality of the hand's own 3D world landmarks in
  every photo of ``tests/data/hands_rgb`` and with the anatomy of un-mirrored portraits (a
  hand whose arm runs to the image-left shoulder of a person facing the camera is labelled
  ``"Right"``): for ordinary, un-mirrored footage the Tasks label is literal. So we keep it as
  is, and swap it only for selfie-mirrored footage (``HandLandmarkerConfig.mirrored_input``).
  :data:`TASKS_LABEL_ASSUMES_MIRRORED` is the single switch should a MediaPipe release change
  its convention; :func:`handedness_from_world_landmarks` checks it from geometry alone.
- **Non-square frames.** MediaPipe's landmark projection assumes a square region of interest
  unless it is given the image dimensions, which the Tasks API does not expose (it logs
  "Using NORM_RECT without IMAGE_DIMENSIONS is only supported for the square ROI" in VIDEO mode).
  We therefore pad each frame at the bottom/right to a square (``pad_to_square=True``) and
  convert normalized coordinates with the padded side, so pixel coordinates are exact.
- Landmark order is MediaPipe's (0 wrist; 1-4 thumb; 5-8 index; 9-12 middle; 13-16 ring;
  17-20 pinky), see ``docs/conventions.md``.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Iterable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ved_data.errors import CaptureError, VedError
from ved_data.perception.hand_model import require_hand_model

logger = logging.getLogger(__name__)

NUM_LANDMARKS = 21
WRIST = 0
#: Handedness names used everywhere in ved-data (the person's real hand), '' = no hand.
HANDEDNESS_VALUES = ("right", "left", "")
HandSelection = Literal["right", "left", "auto"]
RunningMode = Literal["video", "image"]


class FrameFlag(enum.IntFlag):
    """Per-frame reason codes, stored as a bit mask (uint8) so that reasons can combine.

    ``TWO_HANDS`` is informational (the acting hand was still picked); the others make the frame
    invalid (see :data:`INVALIDATING_FLAGS`). ``DEPTH_MISSING`` and ``FIT_RESIDUAL_HIGH`` are
    set by :mod:`ved_data.perception.lifting`.
    """

    OK = 0
    NO_HAND = 1
    TWO_HANDS = 2
    OTHER_HAND_ONLY = 4
    DEPTH_MISSING = 8
    FIT_RESIDUAL_HIGH = 16


INVALIDATING_FLAGS = (FrameFlag.NO_HAND | FrameFlag.OTHER_HAND_ONLY | FrameFlag.DEPTH_MISSING
                      | FrameFlag.FIT_RESIDUAL_HIGH)


def flag_reasons(flag: int) -> list[str]:
    """Names of the reasons set in ``flag``, e.g. ``['two_hands', 'fit_residual_high']``; ``['ok']`` if none."""
    reasons = [member.name.lower() for member in FrameFlag if member.value and int(flag) & member.value]
    return reasons or ["ok"]


def is_valid_flag(flag: np.ndarray | int) -> np.ndarray | bool:
    """True where no invalidating reason is set. Works on a scalar or a ``(T,)`` array."""
    return (np.asarray(flag, dtype=np.int64) & int(INVALIDATING_FLAGS)) == 0


#: Whether the Tasks API's handedness label assumes a mirrored (selfie) image. Measured False
#: for mediapipe 1.2.3 + the 0.10.21 models (see the module docstring and tests/test_landmarks.py).
TASKS_LABEL_ASSUMES_MIRRORED = False


def real_handedness(tasks_label: str, mirrored_input: bool = False) -> str:
    """Map a Tasks API handedness label (``'Left'``/``'Right'``) to the person's real hand.

    The label describes the hand as it appears in the image given to MediaPipe; it is swapped
    when exactly one of "the footage is mirrored" and :data:`TASKS_LABEL_ASSUMES_MIRRORED` holds.
    """
    label = tasks_label.strip().lower()
    if label not in ("right", "left"):
        raise VedError(f"unknown MediaPipe handedness label {tasks_label!r}")
    if mirrored_input != TASKS_LABEL_ASSUMES_MIRRORED:
        return "left" if label == "right" else "right"
    return label


def handedness_from_world_landmarks(world_landmarks: np.ndarray) -> str:
    """The hand's chirality from its ``(21, 3)`` 3D landmarks in a camera-like right-handed frame.

    Why: a label can follow a convention; geometry cannot. For a right hand,
    ``n = (index_MCP - pinky_MCP) x (middle_MCP - wrist)`` points out of the palm, and curled or
    bent fingers lie on the palm side, so the fingertips' offset from the palm centre has a
    positive component along ``n``; for a left hand it is negative. Needs some finger flexion
    (a perfectly flat hand gives no signal) and MediaPipe's z (larger = farther) convention.
    """
    world = np.asarray(world_landmarks, dtype=np.float64)
    if world.shape != (NUM_LANDMARKS, 3):
        raise VedError(f"world_landmarks must be (21, 3), got {world.shape}")
    normal = np.cross(world[5] - world[17], world[9] - world[0])
    palm_centre = world[[0, 5, 9, 13, 17]].mean(axis=0)
    flexion = (world[[8, 12, 16, 20]].mean(axis=0) - palm_centre) @ normal
    return "right" if flexion > 0 else "left"


@dataclass
class HandLandmarkerConfig:
    """Settings of the MediaPipe hand landmarker (the Tasks defaults, plus hand selection)."""

    model_path: Path | str | None = None
    """The ``hand_landmarker.task`` bundle; ``None`` = :func:`~ved_data.perception.hand_model.default_model_path`."""
    num_hands: int = 2
    """Hands the detector may return per frame (2, so that a second hand is seen and flagged)."""
    second_hand_check_frames: int = 10
    """VIDEO mode with ``num_hands`` > 1: how often (in frames) a second hand is looked for; 0 =
    on every frame. MediaPipe runs its palm detector on every frame where it tracks fewer than
    ``num_hands`` hands, i.e. on every frame of the usual one-hand demonstration. So the acting
    hand is tracked by a one-hand landmarker (detector only when the track is lost), and a
    ``num_hands`` landmarker looks at every this-many-th frame, and at every frame while it keeps
    seeing two hands; between its checks a frame reports the tracked hand only."""
    min_hand_detection_confidence: float = 0.5
    min_hand_presence_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    running_mode: RunningMode = "video"
    """``video``: track between frames (needs increasing timestamps); ``image``: each frame afresh."""
    hand_selection: HandSelection = "auto"
    """Which hand acts: the real ``right`` or ``left`` hand, or ``auto`` (the episode's majority)."""
    mirrored_input: bool = False
    """True for selfie-mirrored footage: the real hand is then the mirror of what the image shows."""
    pad_to_square: bool = True
    """Pad frames to a square so MediaPipe's landmark projection is exact on 640x480 frames."""
    tracker_warmup_frames: int = 2
    """VIDEO mode: the first frame is fed this many extra times before the episode (results
    discarded). MediaPipe's first result of a track comes from the palm detector's box, later ones
    from the previous landmarks; on a real 720p frame repeated 12 times the first two frames'
    landmarks lay 8-14 px from the settled ones and their masks were 9 % larger."""
    track_continuity_frac: float = 0.15
    """A lone hand whose wrist is within this fraction of the image diagonal of the last picked
    wrist is taken as the same hand even if its handedness label flipped for a frame."""

    def __post_init__(self) -> None:
        if self.hand_selection not in ("right", "left", "auto"):
            raise VedError(f"hand_selection must be 'right', 'left' or 'auto', got {self.hand_selection!r}")
        if self.running_mode not in ("video", "image"):
            raise VedError(f"running_mode must be 'video' or 'image', got {self.running_mode!r}")
        if self.num_hands < 1:
            raise VedError(f"num_hands must be >= 1, got {self.num_hands}")
        if self.tracker_warmup_frames < 0:
            raise VedError(f"tracker_warmup_frames must be >= 0, got {self.tracker_warmup_frames}")
        if self.second_hand_check_frames < 0:
            raise VedError(f"second_hand_check_frames must be >= 0, got {self.second_hand_check_frames}")

    @property
    def checks_second_hand_periodically(self) -> bool:
        """True when a one-hand tracker plus periodic checks replace the ``num_hands`` tracker."""
        return self.running_mode == "video" and self.num_hands > 1 and self.second_hand_check_frames > 0


@dataclass
class HandDetection:
    """One hand found in one image.

    Attributes:
        landmarks_px: ``(21, 2)`` float32 pixel coordinates (x right, y down) in the original frame.
        world_landmarks: ``(21, 3)`` float32 MediaPipe world landmarks, metres, origin near the hand's
            centre, axes roughly the camera's.
        handedness: the person's real hand, ``'right'`` or ``'left'`` (see :func:`real_handedness`).
        tasks_label: MediaPipe's raw label (``'Left'`` / ``'Right'``).
        score: MediaPipe's handedness score (the only per-hand confidence the Tasks API returns).
    """

    landmarks_px: np.ndarray
    world_landmarks: np.ndarray
    handedness: str
    tasks_label: str
    score: float


@dataclass
class EpisodeLandmarks:
    """Landmarks of the acting hand over one episode of ``T`` frames; missed frames are NaN.

    Attributes:
        landmarks_px: ``(T, 21, 2)`` float32 pixel coordinates; NaN where no hand was picked.
        world_landmarks: ``(T, 21, 3)`` float32 MediaPipe metric world landmarks (hand-centred); NaN if none.
        confidence: ``(T,)`` float32 handedness score of the picked hand; 0 where none.
        handedness: ``(T,)`` str, ``'right'`` / ``'left'`` (real hand) or ``''``.
        num_hands: ``(T,)`` int8 hands the detector returned in the frame.
        flag: ``(T,)`` uint8 :class:`FrameFlag` bit mask.
        valid: ``(T,)`` bool, True where no invalidating flag is set.
        timestamps_ms: ``(T,)`` int64 frame times given to the detector.
        image_size: ``(width, height)`` of the frames in pixels.
        fps: frame rate the timestamps were made from.
        hand: the acting hand the episode resolved to (``'right'`` / ``'left'``; ``''`` if no hand at all).
        source: which backend made these (``'mediapipe'``, ``'precomputed'``, ...).
    """

    landmarks_px: np.ndarray
    world_landmarks: np.ndarray
    confidence: np.ndarray
    handedness: np.ndarray
    num_hands: np.ndarray
    flag: np.ndarray
    valid: np.ndarray
    timestamps_ms: np.ndarray
    image_size: tuple[int, int]
    fps: float
    hand: str = ""
    source: str = "mediapipe"

    def __post_init__(self) -> None:
        self.landmarks_px = np.asarray(self.landmarks_px, dtype=np.float32)
        self.world_landmarks = np.asarray(self.world_landmarks, dtype=np.float32)
        t = self.landmarks_px.shape[0] if self.landmarks_px.ndim == 3 else -1
        expected = {
            "landmarks_px": (self.landmarks_px.shape, (t, NUM_LANDMARKS, 2)),
            "world_landmarks": (self.world_landmarks.shape, (t, NUM_LANDMARKS, 3)),
        }
        self.confidence = np.asarray(self.confidence, dtype=np.float32)
        self.handedness = np.asarray(self.handedness, dtype="<U5")
        self.num_hands = np.asarray(self.num_hands, dtype=np.int8)
        self.flag = np.asarray(self.flag, dtype=np.uint8)
        self.valid = np.asarray(self.valid, dtype=bool)
        self.timestamps_ms = np.asarray(self.timestamps_ms, dtype=np.int64)
        for name in ("confidence", "handedness", "num_hands", "flag", "valid", "timestamps_ms"):
            expected[name] = (getattr(self, name).shape, (t,))
        problems = [f"{name}: shape {actual}, expected {want}" for name, (actual, want) in expected.items()
                    if actual != want]
        bad_hands = sorted(set(self.handedness.tolist()) - set(HANDEDNESS_VALUES))
        if bad_hands:
            problems.append(f"handedness: unknown values {bad_hands}, expected one of {HANDEDNESS_VALUES}")
        if problems:
            raise VedError("EpisodeLandmarks: " + "; ".join(problems))
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))

    @property
    def num_frames(self) -> int:
        return int(self.landmarks_px.shape[0])

    def flag_names(self) -> list[list[str]]:
        """Per frame, the reason names set in :attr:`flag`."""
        return [flag_reasons(value) for value in self.flag]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict following ``schemas/landmarks.schema.json`` (NaN written as null)."""
        def nan_to_none(array: np.ndarray) -> list:
            as_object = array.astype(object)
            as_object[np.isnan(array)] = None
            return as_object.tolist()

        def nan_to_none_or_null(array: np.ndarray) -> list | None:
            return None if np.isnan(array).all() else nan_to_none(array)

        return {
            "schema_version": 1,
            "source": self.source,
            "fps": float(self.fps),
            "image_size": list(self.image_size),
            "hand": self.hand,
            "frames": [
                {
                    "timestamp_ms": int(self.timestamps_ms[i]),
                    "landmarks_px": nan_to_none_or_null(self.landmarks_px[i]),
                    "world_landmarks": nan_to_none_or_null(self.world_landmarks[i]),
                    "confidence": float(self.confidence[i]),
                    "handedness": str(self.handedness[i]),
                    "num_hands": int(self.num_hands[i]),
                    "flags": flag_reasons(int(self.flag[i])),
                }
                for i in range(self.num_frames)
            ],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "EpisodeLandmarks":
        """Inverse of :meth:`to_dict`; unknown keys are ignored, ``valid`` is derived from the flags."""
        frames = data.get("frames", [])
        t = len(frames)

        def array_or_nan(values: Any, width: int) -> np.ndarray:
            if values is None:
                return np.full((NUM_LANDMARKS, width), np.nan, dtype=np.float32)
            return np.array([[np.nan if v is None else v for v in row] for row in values], dtype=np.float32)

        flag = np.array([_flag_from_names(frame.get("flags", ["ok"])) for frame in frames], dtype=np.uint8)
        return cls(
            landmarks_px=np.stack([array_or_nan(f.get("landmarks_px"), 2) for f in frames]) if t else np.zeros((0, NUM_LANDMARKS, 2)),
            world_landmarks=np.stack([array_or_nan(f.get("world_landmarks"), 3) for f in frames]) if t else np.zeros((0, NUM_LANDMARKS, 3)),
            confidence=np.array([f.get("confidence", 0.0) for f in frames], dtype=np.float32),
            handedness=np.array([f.get("handedness", "") for f in frames], dtype="<U5"),
            num_hands=np.array([f.get("num_hands", 0) for f in frames], dtype=np.int8),
            flag=flag,
            valid=is_valid_flag(flag) if t else np.zeros(0, dtype=bool),
            timestamps_ms=np.array([f["timestamp_ms"] for f in frames], dtype=np.int64),
            image_size=tuple(data["image_size"]),
            fps=float(data["fps"]),
            hand=str(data.get("hand", "")),
            source=str(data.get("source", "precomputed")),
        )


def _flag_from_names(names: Iterable[str]) -> int:
    value = 0
    for name in names:
        if name == "ok":
            continue
        try:
            value |= FrameFlag[name.upper()].value
        except KeyError as exc:
            raise VedError(f"unknown landmark flag {name!r}; known: {[m.name.lower() for m in FrameFlag]}") from exc
    return value


def frame_timestamps_ms(num_frames: int, fps: float) -> np.ndarray:
    """``(T,)`` int64 strictly increasing millisecond timestamps for frames at ``fps``."""
    if fps <= 0:
        raise VedError(f"fps must be > 0, got {fps}")
    stamps = np.round(np.arange(num_frames) * (1000.0 / fps)).astype(np.int64)
    # Guard against duplicates at very high fps: the VIDEO mode needs strictly increasing times.
    return np.maximum(stamps, np.arange(num_frames, dtype=np.int64))


# --------------------------------------------------------------------------- MediaPipe glue


@contextmanager
def _open_landmarker(config: HandLandmarkerConfig, mode: RunningMode, num_hands: int | None = None) -> Iterator[Any]:
    """A Tasks ``HandLandmarker`` used as a context manager (closing it avoids a shutdown crash);
    ``num_hands`` overrides the config's."""
    import mediapipe as mp  # noqa: F401  (imported here: only detection needs it)
    from mediapipe.tasks.python import BaseOptions, vision

    model_path = require_hand_model(config.model_path)
    options = vision.HandLandmarkerOptions(
        base_options=BaseOptions(model_asset_path=str(model_path)),
        num_hands=config.num_hands if num_hands is None else num_hands,
        min_hand_detection_confidence=config.min_hand_detection_confidence,
        min_hand_presence_confidence=config.min_hand_presence_confidence,
        min_tracking_confidence=config.min_tracking_confidence,
        running_mode=vision.RunningMode.VIDEO if mode == "video" else vision.RunningMode.IMAGE,
    )
    with vision.HandLandmarker.create_from_options(options) as landmarker:
        yield landmarker


def _check_rgb(rgb: np.ndarray, frame: int | None = None) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise CaptureError(f"expected an RGB uint8 image (H, W, 3), got {rgb.dtype} {rgb.shape}", frame=frame)
    return rgb


def _to_mp_image(rgb: np.ndarray, pad_to_square: bool) -> tuple[Any, np.ndarray]:
    """The MediaPipe image and the ``(2,)`` scale that turns normalized x, y into pixels."""
    import mediapipe as mp

    height, width = rgb.shape[:2]
    if pad_to_square and height != width:
        side = max(height, width)
        padded = np.zeros((side, side, 3), dtype=np.uint8)
        padded[:height, :width] = rgb
        rgb, scale = padded, np.array([side, side], dtype=np.float32)
    else:
        rgb, scale = np.ascontiguousarray(rgb), np.array([width, height], dtype=np.float32)
    return mp.Image(image_format=mp.ImageFormat.SRGB, data=rgb), scale


def _detections_from_result(result: Any, scale: np.ndarray, mirrored_input: bool) -> list[HandDetection]:
    detections = []
    for image_lms, world_lms, categories in zip(result.hand_landmarks, result.hand_world_landmarks,
                                                result.handedness, strict=True):
        best = max(categories, key=lambda c: c.score)
        normalized = np.array([(lm.x, lm.y) for lm in image_lms], dtype=np.float32)
        detections.append(HandDetection(
            landmarks_px=normalized * scale,
            world_landmarks=np.array([(lm.x, lm.y, lm.z) for lm in world_lms], dtype=np.float32),
            handedness=real_handedness(best.category_name, mirrored_input),
            tasks_label=best.category_name,
            score=float(best.score),
        ))
    return detections


def detect_image_hands(rgb: np.ndarray, config: HandLandmarkerConfig | None = None) -> list[HandDetection]:
    """All hands in one RGB photo (IMAGE mode), best handedness score first.

    Args:
        rgb: ``(H, W, 3)`` uint8 RGB image.
        config: detector settings; ``running_mode`` and ``hand_selection`` are ignored.
    """
    config = config or HandLandmarkerConfig()
    rgb = _check_rgb(rgb)
    with _open_landmarker(config, "image") as landmarker:
        image, scale = _to_mp_image(rgb, config.pad_to_square)
        detections = _detections_from_result(landmarker.detect(image), scale, config.mirrored_input)
    return sorted(detections, key=lambda d: -d.score)


# --------------------------------------------------------------------------- hand selection


def resolve_acting_hand(per_frame: list[list[HandDetection]], hand_selection: HandSelection) -> str:
    """The episode's acting hand: the requested one, or for ``auto`` the score-weighted majority
    label over frames showing a single hand (over all detections when no frame shows one alone)."""
    if hand_selection != "auto":
        return hand_selection
    single = [dets[0] for dets in per_frame if len(dets) == 1]
    pool = single or [d for dets in per_frame for d in dets]
    if not pool:
        return ""
    votes = {"right": 0.0, "left": 0.0}
    for detection in pool:
        votes[detection.handedness] += detection.score
    return "right" if votes["right"] >= votes["left"] else "left"


def select_acting_hand(per_frame: list[list[HandDetection]], acting_hand: str, max_wrist_jump_px: float
                       ) -> tuple[list[int | None], np.ndarray]:
    """Per frame, the index of the acting hand's detection (or None) and the ``(T,)`` uint8 flags.

    A detection of the acting hand wins (the one nearest the last picked wrist if there are
    several); a lone hand of the other label is still taken when its wrist is within
    ``max_wrist_jump_px`` of the last picked wrist (MediaPipe's label flickers for a frame).
    """
    picks: list[int | None] = []
    flags = np.zeros(len(per_frame), dtype=np.uint8)
    last_wrist: np.ndarray | None = None
    for t, detections in enumerate(per_frame):
        if not detections:
            picks.append(None)
            flags[t] = FrameFlag.NO_HAND
            continue
        if len(detections) >= 2:
            flags[t] |= FrameFlag.TWO_HANDS
        wrists = np.stack([d.landmarks_px[WRIST] for d in detections])
        jumps = (np.linalg.norm(wrists - last_wrist, axis=1) if last_wrist is not None
                 else np.zeros(len(detections)))
        matching = [i for i, d in enumerate(detections) if d.handedness == acting_hand]
        if matching:
            pick = (min(matching, key=lambda i: jumps[i]) if last_wrist is not None
                    else max(matching, key=lambda i: detections[i].score))
        elif last_wrist is not None and len(detections) == 1 and jumps[0] <= max_wrist_jump_px:
            pick = 0
        else:
            picks.append(None)
            flags[t] |= FrameFlag.OTHER_HAND_ONLY
            continue
        picks.append(pick)
        last_wrist = wrists[pick]
    return picks, flags


# --------------------------------------------------------------------------- episodes


def detect_episode_landmarks(frames: Iterable[np.ndarray], fps: float,
                             config: HandLandmarkerConfig | None = None) -> EpisodeLandmarks:
    """Run the hand landmarker over an episode and keep the acting hand per frame.

    Args:
        frames: ``(H, W, 3)`` uint8 RGB frames, all the same size, in time order.
        fps: frame rate (gives the VIDEO-mode timestamps).
        config: detector and hand-selection settings.

    Returns:
        :class:`EpisodeLandmarks`; frames with no usable hand are NaN and flagged, never filled.
    """
    config = config or HandLandmarkerConfig()
    per_frame: list[list[HandDetection]] = []
    image_size: tuple[int, int] | None = None
    timestamps: list[int] = []
    previous: np.ndarray | None = None
    with ExitStack() as stack:
        hands = _VideoHands(config, stack)
        for t, rgb in enumerate(frames):
            rgb = _check_rgb(rgb, frame=t)
            size = (rgb.shape[1], rgb.shape[0])
            if image_size is None:
                image_size = size
            elif size != image_size:
                raise CaptureError(f"frame size {size} differs from the episode's {image_size}", frame=t)
            stamp = int(frame_timestamps_ms(t + 1, fps)[-1])
            if previous is not None and np.array_equal(rgb, previous):
                # A repeated frame (recorders duplicate frames when they drop some) gets the same
                # answer: MediaPipe's tracker would move its landmarks by a few pixels.
                per_frame.append(per_frame[-1])
                timestamps.append(stamp)
                continue
            previous = rgb
            per_frame.append(hands.detect(rgb, t, stamp))
            timestamps.append(stamp)
    logger.debug("landmarks: second-hand checks on %d of %d frames", hands.checks, len(per_frame))
    image_size = image_size or (0, 0)
    acting_hand = resolve_acting_hand(per_frame, config.hand_selection)
    max_jump = config.track_continuity_frac * float(np.hypot(*image_size))
    picks, flags = select_acting_hand(per_frame, acting_hand, max_jump)
    episode = _assemble_episode(per_frame, picks, flags, np.asarray(timestamps, dtype=np.int64),
                                image_size, fps, acting_hand)
    logger.info("landmarks: %d frames, %d valid, %d with two hands, acting hand %r",
                episode.num_frames, int(episode.valid.sum()),
                int(((episode.flag & FrameFlag.TWO_HANDS) > 0).sum()), acting_hand)
    return episode


#: Two detections whose landmarks lie this close on average (fraction of the image diagonal) are
#: one hand seen by both landmarkers; distinct hands differ by far more unless they overlap whole.
SAME_HAND_DIAGONAL_FRAC = 0.05
#: New-motion cue between checks, on grey thumbnails 1/8 of the frame: pixels changing by more
#: than CHANGE_LEVEL grey levels outside the tracked hand's box (grown by BOX_MARGIN of its size
#: each side), over at least NEW_MOTION_HAND_FRAC of that box's area, make the frame a check.
THUMBNAIL_STEP = 8
CHANGE_LEVEL = 24
BOX_MARGIN = 0.5
NEW_MOTION_HAND_FRAC = 0.2


class _VideoHands:
    """The hands of each frame of an episode, fed in time order (VIDEO or IMAGE mode).

    With `HandLandmarkerConfig.checks_second_hand_periodically`, a one-hand landmarker tracks the
    acting hand on every frame and a `num_hands` landmarker looks for a second hand on check
    frames: every `second_hand_check_frames`-th frame, every frame while the last check saw two
    hands, every frame where the tracked hand is not the acting one as far as known (the tracker
    may lock onto the other hand while both are in view), every frame where something of about a
    hand's size changed away from the tracked hand (a hand entering: `_new_motion`), and every
    frame where it has lost its hand (MediaPipe reports a lost track
    as no hand and detects again only on the next frame; the `num_hands` landmarker, detecting
    on every frame it has fewer hands, would have found it). On a check frame the hands it found that the tracker did not are added to the
    tracker's; otherwise a frame has the tracked hand alone (see the config field's docstring).
    """

    def __init__(self, config: HandLandmarkerConfig, stack: ExitStack):
        self.config = config
        periodic = config.checks_second_hand_periodically
        self.tracker = stack.enter_context(_open_landmarker(config, config.running_mode, 1 if periodic else None))
        self.checker = stack.enter_context(_open_landmarker(config, "video")) if periodic else None
        self.started = False
        self.last_check: int | None = None
        self.hands_at_last_check = 0
        self.checks = 0
        self.tracked_labels: dict[str, int] = {}
        self.previous_thumb: np.ndarray | None = None
        self.previous_boxes: list[np.ndarray] = []

    def detect(self, rgb: np.ndarray, t: int, stamp_ms: int) -> list[HandDetection]:
        config = self.config
        image, scale = _to_mp_image(rgb, config.pad_to_square)
        if config.running_mode != "video":
            return _detections_from_result(self.tracker.detect(image), scale, config.mirrored_input)
        warmup = config.tracker_warmup_frames
        if not self.started:
            for w in range(warmup):  # prime the tracker on the first frame
                self.tracker.detect_for_video(image, w)
            self.started = True
        tracked = _detections_from_result(self.tracker.detect_for_video(image, stamp_ms + warmup), scale,
                                          config.mirrored_input)
        if self.checker is None:
            return tracked
        moved = self._new_motion(rgb, tracked)
        if tracked and not moved and not self._check_due(t, tracked[0]):
            return tracked
        self.last_check, self.checks = t, self.checks + 1
        checked = _detections_from_result(self.checker.detect_for_video(image, stamp_ms + warmup), scale,
                                          config.mirrored_input)
        self.hands_at_last_check = len(checked)
        same_hand_px = SAME_HAND_DIAGONAL_FRAC * float(np.hypot(rgb.shape[0], rgb.shape[1]))
        return merge_hands(tracked, checked, same_hand_px)[: config.num_hands]

    def _check_due(self, t: int, tracked: HandDetection) -> bool:
        expected = self._expected_hand()
        self.tracked_labels[tracked.handedness] = self.tracked_labels.get(tracked.handedness, 0) + 1
        return (self.last_check is None or self.hands_at_last_check > 1
                or t - self.last_check >= self.config.second_hand_check_frames
                or (expected is not None and tracked.handedness != expected))

    def _new_motion(self, rgb: np.ndarray, tracked: list[HandDetection]) -> bool:
        """Whether a hand-sized region away from the tracked hand (now and in the previous frame)
        changed since the previous frame: the cheap cue that a second hand may have come in."""
        import cv2

        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        thumb = cv2.resize(grey, (max(1, rgb.shape[1] // THUMBNAIL_STEP), max(1, rgb.shape[0] // THUMBNAIL_STEP)),
                           interpolation=cv2.INTER_AREA)
        previous, self.previous_thumb = self.previous_thumb, thumb
        boxes, self.previous_boxes = self.previous_boxes, [d.landmarks_px / THUMBNAIL_STEP for d in tracked]
        if previous is None or not tracked:
            return False
        changed = cv2.absdiff(thumb, previous) > CHANGE_LEVEL
        hand_area = 0.0
        for points in boxes + self.previous_boxes:
            low, high = points.min(axis=0), points.max(axis=0)
            hand_area = max(hand_area, float(np.prod(high - low)))
            grow = BOX_MARGIN * (high - low)
            (x0, y0), (x1, y1) = np.floor(low - grow).astype(int), np.ceil(high + grow).astype(int)
            changed[max(0, y0):max(0, y1 + 1), max(0, x0):max(0, x1 + 1)] = False
        return int(changed.sum()) >= max(1.0, NEW_MOTION_HAND_FRAC * hand_area)

    def _expected_hand(self) -> str | None:
        """The acting hand as far as known: the requested one, or the one tracked most so far."""
        if self.config.hand_selection != "auto":
            return self.config.hand_selection
        return max(self.tracked_labels, key=self.tracked_labels.get) if self.tracked_labels else None


def merge_hands(tracked: list[HandDetection], checked: list[HandDetection], same_hand_px: float) -> list[HandDetection]:
    """The tracked hands, then the checked hands that are none of them (mean landmark distance
    above `same_hand_px` from every tracked hand): a tracked hand keeps its tracked landmarks."""
    def is_new(candidate: HandDetection) -> bool:
        return all(float(np.linalg.norm(candidate.landmarks_px - known.landmarks_px, axis=1).mean()) > same_hand_px
                   for known in tracked)

    return list(tracked) + [d for d in checked if is_new(d)]


def _assemble_episode(per_frame: list[list[HandDetection]], picks: list[int | None], flags: np.ndarray,
                      timestamps_ms: np.ndarray, image_size: tuple[int, int], fps: float,
                      acting_hand: str) -> EpisodeLandmarks:
    t = len(per_frame)
    landmarks_px = np.full((t, NUM_LANDMARKS, 2), np.nan, dtype=np.float32)
    world = np.full((t, NUM_LANDMARKS, 3), np.nan, dtype=np.float32)
    confidence = np.zeros(t, dtype=np.float32)
    handedness = np.full(t, "", dtype="<U5")
    for i, (detections, pick) in enumerate(zip(per_frame, picks, strict=True)):
        if pick is None:
            continue
        chosen = detections[pick]
        landmarks_px[i], world[i] = chosen.landmarks_px, chosen.world_landmarks
        confidence[i], handedness[i] = chosen.score, chosen.handedness
    return EpisodeLandmarks(
        landmarks_px=landmarks_px, world_landmarks=world, confidence=confidence, handedness=handedness,
        num_hands=np.array([len(d) for d in per_frame], dtype=np.int8), flag=flags,
        valid=is_valid_flag(flags) if t else np.zeros(0, dtype=bool), timestamps_ms=timestamps_ms,
        image_size=image_size, fps=fps, hand=acting_hand, source="mediapipe",
    )
