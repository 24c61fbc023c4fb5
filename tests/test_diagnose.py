"""The cue-conflict diagnostic: hand-computed d / G_E / G_T / EFR, conflict observations, reference policies, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ved_data.augment import load_dataset_geometry, pose_from_cer
from ved_data.augment.render import cer_footprint, chw_float_to_hwc_uint8
from ved_data.augment.views import load_episode_views
from ved_data.cer import cer_points
from ved_data.diagnose import (
    DiagnosticConfig,
    PolicyContext,
    PolicyLoadError,
    action_distance,
    embodiment_following_rate,
    load_policy,
    observation,
    progress_gains,
    run_diagnostic,
    select_pairs,
)
from ved_data.export.frame_table import load_frame_table
from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE
from ved_data.geometry.rotations import axis_angle_to_matrix, make_pose, pose_to_action

from conftest import ONE_EPISODE_NUM_POINTS as NUM_POINTS  # noqa: E402


@pytest.fixture(scope="module")
def example_dataset(one_episode_dataset: tuple[Path, str]) -> tuple[Path, str]:
    """The bundled example episode_001 exported with NUM_POINTS-point clouds (conftest)."""
    return one_episode_dataset


@pytest.fixture(scope="module")
def table(example_dataset):
    return load_frame_table(*example_dataset)


def _action(position, rotvec=(0.0, 0.0, 0.0), width=0.05) -> np.ndarray:
    return pose_to_action(make_pose(axis_angle_to_matrix(np.asarray(rotvec, float)), np.asarray(position, float)), np.asarray(width))


# --------------------------------------------------------------------------- the quantities, by hand


def test_action_distance_translation_only_rotation_only_and_both() -> None:
    assert np.isclose(action_distance(_action([0, 0, 0]), _action([0.3, 0.4, 0])), 0.5, atol=1e-7)
    assert np.isclose(action_distance(_action([0, 0, 0]), _action([0, 0, 0], [0, 0, np.pi / 2])), 0.06 * np.pi / 2, atol=1e-6)
    both = action_distance(_action([0, 0, 0]), _action([0, 0.1, 0], [np.pi / 3, 0, 0]))
    assert np.isclose(both, 0.1 + 0.06 * np.pi / 3, atol=1e-6)
    assert np.isclose(action_distance(_action([0, 0, 0], width=0.0), _action([0, 0, 0], width=0.09)), 0.0, atol=1e-7)
    assert np.isclose(action_distance(_action([0, 0, 0]), _action([0, 0, 0], [0, 0, 1.0]), lambda_r=0.1), 0.1, atol=1e-6)


def test_progress_gains_translation_only() -> None:
    s, a_i, a_j, a_hat = _action([0, 0, 0]), _action([0.1, 0, 0]), _action([-0.2, 0, 0]), _action([-0.05, 0, 0])
    g_e, g_t, delta = progress_gains(s, a_hat, a_i, a_j)
    assert np.isclose(g_e, 0.2 - 0.15, atol=1e-6) and np.isclose(g_t, 0.1 - 0.15, atol=1e-6) and np.isclose(delta, 0.1, atol=1e-6)


def test_progress_gains_rotation_only() -> None:
    s, a_i, a_j = _action([0, 0, 0]), _action([0, 0, 0], [0, 0, -0.5]), _action([0, 0, 0], [0, 0, 0.5])
    g_e, g_t, delta = progress_gains(s, _action([0, 0, 0], [0, 0, 0.2]), a_i, a_j)
    assert np.isclose(g_e, 0.06 * (0.5 - 0.3), atol=1e-6) and np.isclose(g_t, 0.06 * (0.5 - 0.7), atol=1e-6)
    assert np.isclose(delta, 0.024, atol=1e-6)
    _, _, toward_task = progress_gains(s, _action([0, 0, 0], [0, 0, -0.4]), a_i, a_j)
    assert toward_task < 0


def test_efr_counts_strictly_positive_delta_g() -> None:
    assert embodiment_following_rate(np.array([0.1, -0.2, 0.0, 0.3])) == 0.5
    assert embodiment_following_rate(np.array([-1.0, -1e-9])) == 0.0
    assert np.isnan(embodiment_following_rate(np.zeros(0)))


# --------------------------------------------------------------------------- conflict construction


def test_pairs_are_deterministic_same_episode_and_distinct(table) -> None:
    # Fewer pairs than qualify, so that the seed has a choice to make (the episode's phase 0 and
    # phase 3 give about 20 qualifying pairs; their count moves with the perception stages).
    first = select_pairs(table, 0, 3, n_pairs=5, seed=4)
    assert first == select_pairs(table, 0, 3, n_pairs=5, seed=4) and first != select_pairs(table, 0, 3, n_pairs=5, seed=5)
    assert len(first) == 5
    for pair in first:
        assert table.phase[pair.task_row] == 0 and table.phase[pair.embodiment_row] == 3
        assert table.episode[pair.task_row] == table.episode[pair.embodiment_row]
        assert action_distance(table.actions[pair.task_row], table.actions[pair.embodiment_row]) >= 0.05
    assert select_pairs(table, 0, 3, min_action_distance=10.0) == []


def test_conflict_observation_has_scene_i_and_cer_j_and_nothing_else(example_dataset, table) -> None:
    geometry = load_dataset_geometry(example_dataset[0])
    pair = select_pairs(table, 0, 3, n_pairs=1)[0]
    i, j = pair.task_row, pair.embodiment_row
    obs = observation(table, i, j, geometry)
    cloud, labels = np.asarray(obs["point_cloud"]).reshape(-1, 6), np.asarray(obs["point_cloud_label"])
    assert np.array_equal(cloud[labels == LABEL_SCENE], table.clouds[i][table.labels[i] == LABEL_SCENE])
    expected = cer_points(pose_from_cer(table.cer_pose[j]), float(table.cer_width[j]), geometry.design, geometry.gripper, geometry.voxel_size)
    assert np.array_equal(cloud[labels == LABEL_CER, :3], expected)
    assert np.allclose(cloud[labels == LABEL_CER, :3], table.clouds[j][table.labels[j] == LABEL_CER, :3], atol=1e-6)
    assert np.array_equal(obs["observation.state"], table.states[j]) and np.array_equal(obs["cer.pose"], table.cer_pose[j])
    assert not {"phase", "action", "index", "frame_index", "episode_index", "recovery_eligible"} & set(obs)
    own = observation(table, i, i, geometry)
    assert np.array_equal(own["point_cloud"], table.clouds[i].reshape(-1)) and np.array_equal(own["point_cloud_label"], table.labels[i])


def test_composited_view_moves_the_cer(example_dataset, table) -> None:
    geometry = load_dataset_geometry(example_dataset[0])
    pair = select_pairs(table, 0, 3, n_pairs=1)[0]
    views = load_episode_views(table, int(table.episode[pair.task_row]), geometry, "observation.images.cam")
    obs = observation(table, pair.task_row, pair.embodiment_row, geometry, views, "observation.images.cam")
    image = chw_float_to_hwc_uint8(obs["observation.images.cam"])
    cer_j = cer_points(pose_from_cer(table.cer_pose[pair.embodiment_row]), float(table.cer_width[pair.embodiment_row]), geometry.design, geometry.gripper)
    new = cer_footprint(cer_j, geometry.intrinsics, geometry.voxel_size, grow_px=0)
    assert new.any() and np.all(image[new] == 0)  # the CER of frame j is drawn (black)
    old = views.footprints[np.flatnonzero(views.rows == pair.task_row)[0]] & ~cer_footprint(cer_j, geometry.intrinsics, geometry.voxel_size)
    original = views.view(pair.task_row)
    assert (np.abs(image[old].astype(int) - original[old].astype(int)).sum(axis=1) > 30).mean() > 0.5  # frame i's CER is painted over


# --------------------------------------------------------------------------- reference policies and the CLI


def test_task_following_policy_has_efr_0_and_cer_following_efr_1(example_dataset) -> None:
    root, repo_id = example_dataset
    config = DiagnosticConfig(n_pairs=20, rgb="none")
    task = run_diagnostic(root, "ved_data.reference_policies:task_following", config, repo_id)
    cer = run_diagnostic(root, "ved_data.reference_policies:cer_following", config, repo_id)
    assert len(task["pairs"]) >= 10 and sum(p["n"] for p in task["pairs"]) >= 150
    assert task["efr_overall"] == 0.0 and all(p["efr"] == 0.0 for p in task["pairs"])
    assert cer["efr_overall"] == 1.0 and all(p["efr"] == 1.0 for p in cer["pairs"])
    for report in (task, cer):  # sanity check on unconflicted o_i, o_j: both memorize the demonstration
        assert all(p["sanity_mean_d_task"] < 1e-6 and p["sanity_mean_d_embodiment"] < 1e-6 for p in report["pairs"])
    assert all(p["mean_delta_g"] < 0 for p in task["pairs"]) and all(p["mean_delta_g"] > 0 for p in cer["pairs"])


def test_policy_specs_that_name_nothing_fail_clearly(example_dataset, table, tmp_path: Path) -> None:
    context = PolicyContext(example_dataset[0], table, load_dataset_geometry(example_dataset[0]))
    with pytest.raises(PolicyLoadError, match="config.json"):
        load_policy(str(tmp_path), context)
    with pytest.raises(PolicyLoadError, match="cannot import"):
        load_policy("no_such_module_xyz:policy", context)
    with pytest.raises(PolicyLoadError, match="no callable"):
        load_policy("ved_data.reference_policies:nothing_here", context)
    with pytest.raises(PolicyLoadError, match="module:function"):
        load_policy("not-a-spec", context)
    assert callable(load_policy("ved_data.reference_policies:cer_following", context))


def test_cli_prints_the_table_and_writes_json(example_dataset, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from ved_data_cli.app import app

    output = tmp_path / "efr.json"
    result = CliRunner().invoke(app, [
        "diagnose", str(example_dataset[0]), "--policy", "ved_data.reference_policies:cer_following",
        "--pairs", "3", "--phase-pairs", "0>3,3>0", "--rgb", "composite", "--output", str(output),
    ])
    assert result.exit_code == 0, result.output
    assert "EFR" in result.output and "approach" in result.output
    report = json.loads(output.read_text())
    assert [(p["phase_i"], p["phase_j"]) for p in report["pairs"]] == [(0, 3), (3, 0)]
    assert all(p["n"] == 3 and p["efr"] == 1.0 for p in report["pairs"]) and report["rgb_note"]
