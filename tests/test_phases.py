"""Tests of ved_data.retarget.phases on synthetic width/speed profiles with known boundaries."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError

from ved_data.errors import CaptureError
from ved_data.geometry.rotations import make_pose
from ved_data.retarget.phases import (
    Phase,
    PhaseConfig,
    apply_phase_override,
    load_phase_override,
    recovery_eligible,
    segment_phases,
)

FPS = 30.0
N = 130
OPEN, CLOSED = 0.08, 0.01
# known boundaries: first frame of grasp, transport, release, retreat
TRUE = {"grasp": 30, "transport": 48, "release": 80, "retreat": 90}


def width_profile(ramp: str = "linear") -> np.ndarray:
    """Open until 30, closing over 30..40, closed until 80, opening over 80..90, open after."""
    t = np.arange(N, dtype=float)
    closing = np.clip((t - 30) / 10, 0, 1)
    opening = np.clip((t - 80) / 10, 0, 1)
    if ramp == "cosine":
        closing = (1 - np.cos(np.pi * closing)) / 2
        opening = (1 - np.cos(np.pi * opening)) / 2
    return OPEN - (OPEN - CLOSED) * (closing - opening)


def position_profile() -> np.ndarray:
    """Moving at 0.3 m/s until 25, still until 48 (grasp), moving until 75 (transport), still until 95, moving after."""
    speed = np.zeros(N)
    speed[:25] = 0.3
    speed[48:75] = 0.25
    speed[95:] = 0.2
    x = np.concatenate([[0.0], np.cumsum(speed[:-1])]) / FPS
    return np.stack([x, 0.1 * np.ones(N), 0.6 + 0.3 * x], axis=1)


def boundaries(phase: np.ndarray) -> dict[str, int]:
    return {p.name.lower(): int(np.argmax(phase == p)) for p in Phase if p != Phase.APPROACH and np.any(phase == p)}


def assert_monotone(phase: np.ndarray) -> None:
    assert np.all(np.diff(phase.astype(int)) >= 0)


@pytest.mark.parametrize("ramp", ["linear", "cosine"])
def test_clean_profiles_match_known_boundaries(ramp):
    phase = segment_phases(width_profile(ramp), position_profile(), FPS)
    assert phase.dtype == np.int8 and phase.shape == (N,)
    assert_monotone(phase)
    found = boundaries(phase)
    assert set(found) == set(TRUE)
    for name, frame in TRUE.items():
        assert abs(found[name] - frame) <= (1 if ramp == "linear" else 3), (name, found)


@pytest.mark.parametrize("seed", range(5))
def test_noisy_profiles_within_three_frames(seed):
    rng = np.random.default_rng(seed)
    width = width_profile() + rng.normal(scale=0.002, size=N)
    width[15] = 0.0  # a one-frame dropout of the width during approach
    positions = position_profile() + rng.normal(scale=0.001, size=(N, 3))
    phase = segment_phases(width, positions, FPS)
    assert_monotone(phase)
    found = boundaries(phase)
    assert set(found) == set(TRUE)
    for name, frame in TRUE.items():
        assert abs(found[name] - frame) <= 3, (name, found)


def test_episode_without_grasp_is_all_approach():
    rng = np.random.default_rng(3)
    assert np.all(segment_phases(0.07 + rng.normal(scale=0.002, size=N), position_profile(), FPS) == Phase.APPROACH)
    # closed from the first frame: no observed closing, so no grasp either
    closed_first = np.where(np.arange(N) < 60, CLOSED, OPEN)
    assert np.all(segment_phases(closed_first, position_profile(), FPS) == Phase.APPROACH)


def test_episode_that_never_reopens_has_no_release():
    width = np.where(np.arange(N) < 40, OPEN, CLOSED)
    phase = segment_phases(width, position_profile(), FPS)
    assert set(np.unique(phase)) == {Phase.APPROACH, Phase.GRASP, Phase.TRANSPORT}
    assert abs(boundaries(phase)["grasp"] - 40) <= 1


def test_config_from_dict():
    assert PhaseConfig.model_validate({"moving_speed": 0.1}).moving_speed == 0.1
    with pytest.raises(ValidationError):
        PhaseConfig.model_validate({"speed": 0.1})


# --------------------------------------------------------------------------- overrides


def test_boundary_override_merges_with_detected(tmp_path):
    (tmp_path / "phases.json").write_text(json.dumps({"boundaries": {"transport": 55, "retreat": 100}, "note": "x"}))
    override = load_phase_override(tmp_path)  # the episode folder works too
    phase = segment_phases(width_profile(), position_profile(), FPS)
    detected = boundaries(phase)
    out = apply_phase_override(phase, override)
    assert_monotone(out)
    found = boundaries(out)
    assert found["transport"] == 55 and found["retreat"] == 100
    assert found["grasp"] == detected["grasp"] and found["release"] == detected["release"]


def test_boundary_override_conflicting_with_detected_phase_raises(tmp_path):
    path = tmp_path / "phases.json"
    path.write_text(json.dumps({"boundaries": {"grasp": 60}}))  # detected transport starts at ~48
    phase = segment_phases(width_profile(), position_profile(), FPS)
    with pytest.raises(CaptureError, match="transport"):
        apply_phase_override(phase, load_phase_override(path))
    path.write_text(json.dumps({"boundaries": {"grasp": 60, "transport": 70}}))
    found = boundaries(apply_phase_override(phase, load_phase_override(path)))
    assert found["grasp"] == 60 and found["transport"] == 70 and found["release"] == TRUE["release"]


def test_boundary_beyond_end_removes_phase(tmp_path):
    path = tmp_path / "phases.json"
    path.write_text(json.dumps({"boundaries": {"release": 500, "retreat": 500}}))
    out = apply_phase_override(segment_phases(width_profile(), position_profile(), FPS), load_phase_override(path))
    assert Phase.RELEASE not in out and Phase.RETREAT not in out


def test_boundary_override_adds_phase_missing_from_detection(tmp_path):
    path = tmp_path / "phases.json"
    path.write_text(json.dumps({"boundaries": {"retreat": 100}}))
    never_reopens = np.where(np.arange(N) < 40, OPEN, CLOSED)
    out = apply_phase_override(segment_phases(never_reopens, position_profile(), FPS), load_phase_override(path))
    found = boundaries(out)
    assert found["retreat"] == 100 and "release" not in found and found["transport"] < 100
    assert_monotone(out)


def test_per_frame_override(tmp_path):
    codes = [0] * 10 + [1] * 5 + [2] * 5
    path = tmp_path / "phases.json"
    path.write_text(json.dumps({"per_frame": codes}))
    out = apply_phase_override(np.zeros(20, np.int8), load_phase_override(path))
    assert out.tolist() == codes and out.dtype == np.int8
    assert load_phase_override(path).apply(np.zeros(20, np.int8)).tolist() == codes
    with pytest.raises(CaptureError):
        apply_phase_override(np.zeros(21, np.int8), load_phase_override(path))


@pytest.mark.parametrize(
    "content",
    [
        {"boundaries": {"grab": 3}},
        {"boundaries": {"grasp": -1}},
        {"boundaries": {"grasp": 20, "transport": 10}},
        {"per_frame": [0, 7]},
        {"boundaries": {"grasp": 1}, "per_frame": [0]},
        {},
    ],
)
def test_invalid_override_raises_naming_file(tmp_path, content):
    path = tmp_path / "phases.json"
    path.write_text(json.dumps(content))
    with pytest.raises(CaptureError, match="phases.json"):
        load_phase_override(path)


def test_missing_override_is_none(tmp_path):
    assert load_phase_override(tmp_path / "phases.json") is None
    assert apply_phase_override(np.ones(4, np.int8), None).tolist() == [1, 1, 1, 1]


# --------------------------------------------------------------------------- recovery eligibility


def test_recovery_eligible_rules():
    phase = np.array([0, 0, 0, 0, 1, 2, 3, 4, 4, 4], dtype=np.int8)
    width = np.array([0.08, 0.005, 0.08, 0.08, 0.08, 0.01, 0.08, 0.08, 0.08, np.nan])
    T = np.broadcast_to(make_pose(np.eye(3), np.zeros(3)), (10, 4, 4)).copy()
    T[3] = np.nan
    distance = np.array([0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.01, 0.1, 0.1])
    # frame 0 open approach; 1 closed; 2 open approach; 3 no pose; 4-6 grasp/transport/release;
    # 7 retreat but touching the scene; 8 open retreat; 9 unknown width
    expected_without_scene = [True, False, True, False, False, False, False, True, True, False]
    expected_with_scene = [True, False, True, False, False, False, False, False, True, False]
    assert recovery_eligible(phase, width, T, None).tolist() == expected_without_scene
    assert recovery_eligible(phase, width, T, distance).tolist() == expected_with_scene
    relaxed = PhaseConfig(min_contact_distance=0.005, eligible_phases=(0,))
    assert recovery_eligible(phase, width, T, distance, relaxed).tolist() == [True, False, True] + [False] * 7
    with pytest.raises(ValueError):
        recovery_eligible(phase, width[:-1], T, None)


def test_noisy_hold_and_a_narrower_reopening_keep_all_phases():
    """A partly hidden thumb makes the held width drift above the closed level, and the hand
    re-opens less wide than it started: the hold must not be cut short, and release/retreat
    must still be found."""
    t = np.arange(N, dtype=float)
    width = OPEN - (OPEN - CLOSED) * np.clip((t - 30) / 10, 0, 1)
    width += 0.022 * np.exp(-0.5 * ((t - 62) / 5) ** 2)              # drift while holding
    reopened = 0.065                                                  # below the open level
    width = np.where(t >= 80, CLOSED + (reopened - CLOSED) * np.clip((t - 80) / 10, 0, 1), width)
    phase = segment_phases(width, position_profile(), FPS)
    assert_monotone(phase)
    found = boundaries(phase)
    assert set(found) == set(TRUE)
    for name, frame in TRUE.items():
        assert abs(found[name] - frame) <= 3, (name, found)
