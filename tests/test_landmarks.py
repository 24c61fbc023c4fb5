"""MediaPipe landmarks on real photos (IMAGE mode) and short episodes (VIDEO mode), hand
selection, the handedness convention, and the landmark backends (precomputed round trips)."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest

from conftest import TEST_DATA
from ved_data.errors import VedError
from ved_data.perception.backends import (
    MediaPipeLandmarkBackend,
    PrecomputedLandmarkBackend,
    get_landmark_backend,
    read_landmarks_file,
    write_landmarks_file,
)
from ved_data.perception.landmarks import (
    EpisodeLandmarks,
    FrameFlag,
    HandDetection,
    HandLandmarkerConfig,
    detect_episode_landmarks,
    detect_image_hands,
    flag_reasons,
    handedness_from_world_landmarks,
    merge_hands,
    real_handedness,
    select_acting_hand,
)

PHOTOS = TEST_DATA / "hands_rgb"
IMAGE_CONFIG = HandLandmarkerConfig(num_hands=2, min_hand_detection_confidence=0.5)


def readme_table() -> dict[str, tuple[int, list[str]]]:
    """image -> (hands found, Tasks labels) from the table in tests/data/hands_rgb/DETECTIONS.md."""
    rows = {}
    for line in (PHOTOS / "DETECTIONS.md").read_text().splitlines():
        match = re.match(r"\|\s*(\S+\.jpg)\s*\|\s*(\d+)[^|]*\|([^|]*)\|", line)
        if match:
            rows[match.group(1)] = (int(match.group(2)), re.findall(r"(Left|Right)", match.group(3)))
    return rows


def load_rgb(name: str) -> np.ndarray:
    bgr = cv2.imread(str(PHOTOS / name))
    assert bgr is not None, name
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def letterbox(rgb: np.ndarray, size=(640, 480), shift_x: int = 0) -> np.ndarray:
    """The photo scaled into a (480, 640) frame, shifted right by shift_x pixels."""
    w, h = size
    s = min(w / rgb.shape[1], h / rgb.shape[0]) * 0.9
    small = cv2.resize(rgb, (int(rgb.shape[1] * s), int(rgb.shape[0] * s)))
    frame = np.full((h, w, 3), 30, np.uint8)
    y0, x0 = (h - small.shape[0]) // 2, (w - small.shape[1]) // 2 - 40 + shift_x
    frame[y0:y0 + small.shape[0], x0:x0 + small.shape[1]] = small
    return frame


@pytest.fixture(scope="module")
def photo_detections() -> dict[str, list[HandDetection]]:
    return {path.name: detect_image_hands(load_rgb(path.name), IMAGE_CONFIG) for path in sorted(PHOTOS.glob("*.jpg"))}


def test_hand_counts_match_the_data_readme(photo_detections):
    table = readme_table()
    assert len(table) == 19 and set(table) == set(photo_detections)
    found = {name: len(dets) for name, dets in photo_detections.items()}
    assert found == {name: count for name, (count, _) in table.items()}


def test_tasks_labels_match_the_readme_and_the_hands_own_geometry(photo_detections):
    """The Tasks label agrees with the chirality of the hand's own 3D landmarks on every photo,
    so for un-mirrored images it names the real hand (see landmarks.py's docstring)."""
    table = readme_table()
    for name, detections in photo_detections.items():
        assert sorted(d.tasks_label for d in detections) == sorted(table[name][1]), name
        for d in detections:
            assert d.handedness == d.tasks_label.lower() == handedness_from_world_landmarks(d.world_landmarks), name
            assert d.landmarks_px.shape == (21, 2) and d.world_landmarks.shape == (21, 3)
            h, w = load_rgb(name).shape[:2]
            assert np.all((d.landmarks_px > -0.1 * w) & (d.landmarks_px < 1.1 * max(w, h)))
            # world landmarks are metric and hand-sized: wrist to middle MCP 5-12 cm
            assert 0.05 < np.linalg.norm(d.world_landmarks[9] - d.world_landmarks[0]) < 0.12


def test_portrait_anatomy_fixes_the_convention(photo_detections):
    """google_sample_woman_hands: a portrait of a woman facing the camera; the raised hand's arm
    runs to the image-left shoulder (her right), the lower one's to the image-right (her left)."""
    detections = sorted(photo_detections["google_sample_woman_hands.jpg"], key=lambda d: d.landmarks_px[0, 1])
    upper, lower = detections
    assert (upper.handedness, lower.handedness) == ("right", "left")


def test_handedness_mapping_swaps_only_for_mirrored_footage():
    assert real_handedness("Right") == "right" and real_handedness("Left") == "left"
    assert real_handedness("Right", mirrored_input=True) == "left"
    with pytest.raises(VedError):
        real_handedness("Both")
    flat = np.zeros((21, 3))
    flat[[5, 9, 13, 17]] = [[0.02, -0.08, 0], [0, -0.09, 0], [-0.02, -0.085, 0], [-0.04, -0.075, 0]]
    curled = flat.copy()
    curled[[8, 12, 16, 20]] = flat[[5, 9, 13, 17]] + [0, 0.03, -0.03]     # fingertips towards the camera
    mirrored = curled * [-1, 1, 1]
    assert handedness_from_world_landmarks(curled) != handedness_from_world_landmarks(mirrored)


def test_video_episode_tracks_flags_gaps_and_uses_real_pixels():
    photo = load_rgb("none_00b85ea4.jpg")
    shifts = [0, 4, 8, 12, 16, 20, 24, 28, 32, 36]
    frames = [letterbox(photo, shift_x=s) for s in shifts]
    frames[3] = np.full_like(frames[3], 30)                               # the hand leaves for two frames
    frames[4] = np.full_like(frames[4], 30)
    episode = detect_episode_landmarks(frames, fps=15.0, config=HandLandmarkerConfig(hand_selection="auto"))
    assert episode.num_frames == 10 and episode.image_size == (640, 480)
    assert np.all(np.diff(episode.timestamps_ms) > 0) and episode.timestamps_ms[1] == 67
    assert list(episode.valid) == [True, True, True, False, False, True, True, True, True, True]
    assert flag_reasons(episode.flag[3]) == ["no_hand"] and np.isnan(episode.landmarks_px[3]).all()
    assert np.isnan(episode.world_landmarks[4]).all() and episode.handedness[4] == ""
    label = readme_table()["none_00b85ea4.jpg"][1][0].lower()          # one hand, labelled in the README
    assert episode.hand == label and set(episode.handedness[episode.valid]) == {label}
    # the landmarks move with the image (4 px per frame), in real pixels of the 640x480 frame
    wrist_x = episode.landmarks_px[episode.valid, 0, 0]
    moved = wrist_x - wrist_x[0]
    expected = np.array(shifts)[episode.valid] - shifts[0]
    assert np.max(np.abs(moved - expected)) < 3.0
    single = detect_image_hands(frames[0], IMAGE_CONFIG)[0]
    assert np.abs(single.landmarks_px - episode.landmarks_px[0]).mean() < 2.0


def test_two_hands_are_flagged_and_the_requested_hand_is_picked():
    frames = [letterbox(load_rgb("google_sample_woman_hands.jpg"))] * 3
    for wanted in ("right", "left"):
        episode = detect_episode_landmarks(frames, 10.0, HandLandmarkerConfig(hand_selection=wanted))
        assert list(episode.num_hands) == [2, 2, 2]
        assert all(flag_reasons(f) == ["two_hands"] for f in episode.flag) and episode.valid.all()
        assert set(episode.handedness) == {wanted}


def test_a_second_hand_entering_is_found_by_the_periodic_check():
    """One tracked hand, then frames with two: the one-hand tracker sees one of them (here the
    other hand first), the checks (every 3rd frame, and every frame while the tracked hand is not
    the requested one or two are in view) find both: the flags are those of a two-hand tracker."""
    one = [letterbox(load_rgb("none_00b85ea4.jpg"), shift_x=2 * i) for i in range(5)]
    two = [letterbox(load_rgb("google_sample_woman_hands.jpg"), shift_x=2 * i) for i in range(7)]
    config = HandLandmarkerConfig(hand_selection="right", second_hand_check_frames=3)
    assert config.checks_second_hand_periodically
    episode = detect_episode_landmarks(one + two, 10.0, config)
    assert list(episode.num_hands[:5]) == [1] * 5
    assert list(episode.num_hands[6:]) == [2] * 6
    assert all(flag_reasons(f) == ["two_hands"] for f in episode.flag[6:])
    assert set(episode.handedness[episode.valid]) == {"right"}
    every_frame = detect_episode_landmarks(one + two, 10.0, HandLandmarkerConfig(hand_selection="right", second_hand_check_frames=0))
    np.testing.assert_array_equal(episode.flag, every_frame.flag)
    np.testing.assert_array_equal(episode.num_hands, every_frame.num_hands)
    assert np.abs(episode.landmarks_px[episode.valid] - every_frame.landmarks_px[episode.valid]).max() < 3.0


def test_merged_hands_keep_the_tracked_one_and_add_only_new_hands():
    tracked = [_detection(100, "right")]
    same = _detection(104, "right")           # the tracked hand as the check saw it
    other = _detection(400, "left")
    merged = merge_hands(tracked, [same, other], same_hand_px=20.0)
    assert merged == [tracked[0], other]
    assert merge_hands([], [same, other], 20.0) == [same, other]
    assert merge_hands(tracked, [], 20.0) == tracked
    with pytest.raises(VedError, match="second_hand_check_frames"):
        HandLandmarkerConfig(second_hand_check_frames=-1)
    assert not HandLandmarkerConfig(num_hands=1).checks_second_hand_periodically
    assert not HandLandmarkerConfig(running_mode="image").checks_second_hand_periodically


def _detection(x: float, hand: str, score: float = 0.9) -> HandDetection:
    px = np.full((21, 2), [x, 100.0], dtype=np.float32)
    return HandDetection(px, np.zeros((21, 3), np.float32), hand, hand.title(), score)


def test_selection_rides_over_label_flicker_but_not_over_the_other_hand():
    frames = [[_detection(100, "right")], [_detection(104, "left")], [_detection(108, "right")],
              [_detection(400, "left")], [], [_detection(110, "right"), _detection(420, "left")]]
    picks, flags = select_acting_hand(frames, "right", max_wrist_jump_px=50)
    assert picks == [0, 0, 0, None, None, 0]
    assert [flag_reasons(f) for f in flags] == [["ok"], ["ok"], ["ok"], ["other_hand_only"], ["no_hand"], ["two_hands"]]


def test_unknown_selection_is_refused():
    with pytest.raises(VedError, match="hand_selection"):
        HandLandmarkerConfig(hand_selection="both")


def test_synthetic_right_hand_of_the_project_is_called_right():
    """The project's own renderer builds a geometric right hand; MediaPipe must call it right."""
    from ved_data.synth.episode import SynthEpisodeConfig, render_episode

    synthetic = render_episode(SynthEpisodeConfig(seed=0, n_frames=10, occlusion=False))
    episode = detect_episode_landmarks(list(synthetic.color), synthetic.config.fps,
                                       HandLandmarkerConfig(hand_selection="right"))
    assert episode.valid.sum() >= 8 and episode.hand == "right"
    error = np.linalg.norm(episode.landmarks_px[episode.valid] - synthetic.keypoints_2d[episode.valid], axis=2)
    assert np.median(error) < 8.0


# ----------------------------------------------------------------------------- backends


def sample_episode() -> EpisodeLandmarks:
    rng = np.random.default_rng(0)
    t = 4
    px = rng.uniform(0, 640, (t, 21, 2)).astype(np.float32)
    world = rng.normal(0, 0.04, (t, 21, 3)).astype(np.float32)
    px[2], world[2] = np.nan, np.nan
    px[3, 7] = np.nan                                       # one missing landmark inside a frame
    flag = np.array([0, FrameFlag.TWO_HANDS, FrameFlag.NO_HAND, 0], np.uint8)
    return EpisodeLandmarks(px, world, np.array([0.9, 0.8, 0.0, 0.7]), np.array(["right", "right", "", "right"]),
                            np.array([1, 2, 0, 1]), flag, flag != FrameFlag.NO_HAND, np.array([0, 33, 67, 100]),
                            (640, 480), 30.0, hand="right", source="wilor")


@pytest.mark.parametrize("suffix", [".json", ".parquet"])
def test_precomputed_landmarks_round_trip(tmp_path, suffix):
    original = sample_episode()
    path = write_landmarks_file(original, tmp_path / f"ep_000{suffix}")
    for backend in (get_landmark_backend("precomputed", path=path),
                    PrecomputedLandmarkBackend(tmp_path)):
        loaded = backend.detect(None, 30.0, episode="ep_000")
        assert backend.name == "precomputed"
        np.testing.assert_array_equal(loaded.landmarks_px, original.landmarks_px)
        np.testing.assert_array_equal(loaded.world_landmarks, original.world_landmarks)
        np.testing.assert_array_equal(loaded.flag, original.flag)
        np.testing.assert_array_equal(loaded.valid, original.valid)
        assert list(loaded.handedness) == list(original.handedness) and loaded.hand == "right"
        assert loaded.source == "wilor" and loaded.image_size == (640, 480)


def test_precomputed_file_breaking_the_schema_is_refused(tmp_path):
    data = sample_episode().to_dict()
    data["frames"][0]["landmarks_px"] = data["frames"][0]["landmarks_px"][:20]
    data["frames"][1]["flags"] = ["sideways"]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(VedError, match="landmarks.schema.json") as info:
        read_landmarks_file(bad)
    assert "frames/0/landmarks_px" in str(info.value) and "frames/1/flags/0" in str(info.value)
    with pytest.raises(VedError, match="no ep_9.json"):
        PrecomputedLandmarkBackend(tmp_path).detect(episode="ep_9")
    with pytest.raises(VedError, match="4 frames of landmarks"):
        get_landmark_backend("precomputed", path=write_landmarks_file(sample_episode(), tmp_path / "ok.json")).detect([1, 2], 30.0)


def test_landmark_registry_names_and_errors():
    assert isinstance(get_landmark_backend(), MediaPipeLandmarkBackend)
    assert get_landmark_backend("mediapipe", hand_selection="left").config.hand_selection == "left"
    with pytest.raises(VedError, match="unknown landmark backend 'wilor'; available: mediapipe, precomputed"):
        get_landmark_backend("wilor")
    with pytest.raises(VedError, match="bad options"):
        get_landmark_backend("mediapipe", not_an_option=1)
