"""Retargeting on the bundled example against the generator's ground truth (never read by the pipeline)."""

from __future__ import annotations

import numpy as np

from conftest import EXAMPLE_RAW
from ved_data import artifacts
from ved_data.bench.synthetic import load_ground_truth
from ved_data.geometry.rotations import geodesic_angle

PHASE_TOLERANCE_FRAMES = 3


def _phase_starts(phase: np.ndarray) -> dict[int, int]:
    """First frame of each phase code present (phases are contiguous and ordered)."""
    return {int(p): int(np.flatnonzero(phase == p)[0]) for p in np.unique(phase)}


def _episodes(example_build: dict):
    for episode in example_build["ingest"].episodes:
        actions = artifacts.load_table(episode.artifact("actions")[0] / artifacts.ACTIONS_TABLE)
        yield episode.episode, actions, load_ground_truth(EXAMPLE_RAW / episode.episode)


def test_phase_segmentation_matches_the_scripted_phases(example_build: dict) -> None:
    for name, actions, truth in _episodes(example_build):
        kept = actions["kept"].astype(bool)
        ours = _phase_starts(actions["phase"][kept])
        scripted = _phase_starts(truth.phase[kept])
        assert set(ours) == set(scripted) == {0, 1, 2, 3, 4}, name
        for phase, start in scripted.items():
            assert abs(ours[phase] - start) <= PHASE_TOLERANCE_FRAMES, (name, phase, ours, scripted)


def test_recovery_eligible_only_while_open_and_free(example_build: dict) -> None:
    for name, actions, truth in _episodes(example_build):
        eligible = actions["recovery_eligible"].astype(bool)
        assert eligible.any(), name
        assert set(np.unique(actions["phase"][eligible])) <= {0, 4}, name
        # never while the true gripper holds the object (scripted grasp/transport/release)
        assert not np.any(eligible & np.isin(truth.phase, [1, 2, 3]) & (truth.gripper_width < 0.05)), name


def test_retargeted_poses_follow_the_true_gripper(example_build: dict) -> None:
    for name, actions, truth in _episodes(example_build):
        kept = actions["kept"].astype(bool)
        translation_mm = 1e3 * np.linalg.norm(actions["pose"][kept, :3, 3] - truth.T_cam_gripper[kept, :3, 3], axis=1)
        rotation_deg = np.degrees(geodesic_angle(actions["pose"][kept, :3, :3], truth.T_cam_gripper[kept, :3, :3]))
        width_mm = 1e3 * np.abs(actions["width"][kept] - truth.gripper_width[kept])
        # loose bounds: the accuracy figures themselves come from `ved-data bench retarget`
        assert np.median(translation_mm) < 15, (name, np.median(translation_mm))
        assert np.median(rotation_deg) < 10, (name, np.median(rotation_deg))
        assert np.median(width_mm) < 10, (name, np.median(width_mm))


def test_a_hidden_thumb_tip_does_not_turn_the_gripper(example_build: dict) -> None:
    """Where the cup hides the thumb tip (the truth's visibility, never seen by the pipeline) the
    opening axis follows the palm-frame model: the tips as lifted gave 15-18 degrees here."""
    hidden_errors = []
    for name, actions, truth in _episodes(example_build):
        kept = actions["kept"].astype(bool)
        hidden = kept & ~truth.tip_surface_visible.all(axis=1)
        hidden_errors.append(np.degrees(geodesic_angle(actions["pose"][hidden, :3, :3], truth.T_cam_gripper[hidden, :3, :3])))
    errors = np.concatenate(hidden_errors)
    assert errors.size >= 20  # the example does hide the thumb
    assert np.median(errors) < 8, np.median(errors)
