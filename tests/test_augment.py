"""Configuration-decorrelation augmentation: recovery geometry, the transform's guarantees, loaders, offline datasets."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ved_data.augment import (
    AugmentConfig,
    AugmentedDataset,
    ConfigDecorrelationAugment,
    bench_augment,
    load_dataset_geometry,
    perturb_pose,
    pose_from_cer,
    recovery_action_chunk,
    recovery_trajectory,
    sample_perturbation,
    sample_rng,
)
from ved_data.augment.collision import any_within, within_mask
from ved_data.augment.config import chunk_delta_timestamps
from ved_data.augment.materialize import materialize_augmented
from ved_data.cer import cer_points
from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE, pack_cloud
from ved_data.geometry.rotations import axis_angle_to_matrix, geodesic_angle, make_pose, matrix_to_axis_angle

torch.set_num_threads(1)
from conftest import ONE_EPISODE_NUM_POINTS as NUM_POINTS  # noqa: E402
CHUNK = 20


@pytest.fixture(scope="module")
def example_dataset(one_episode_dataset: tuple[Path, str]) -> tuple[Path, str]:
    """The bundled example episode_001 exported with NUM_POINTS-point clouds (conftest)."""
    return one_episode_dataset


@pytest.fixture(scope="module")
def base(example_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, repo_id = example_dataset
    return LeRobotDataset(repo_id, root=root, delta_timestamps=chunk_delta_timestamps(10, CHUNK))


@pytest.fixture(scope="module")
def items(base) -> list[dict]:
    """Decoded samples: every recovery-eligible one and a few that are not."""
    eligible = np.asarray(base.hf_dataset.with_format("numpy")["recovery_eligible"]).reshape(-1)
    rows = list(np.flatnonzero(eligible)) + list(np.flatnonzero(~eligible)[:3])
    return [base[int(r)] for r in rows]


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    return make_pose(axis_angle_to_matrix(rng.normal(size=3)), rng.uniform(-0.3, 0.3, size=3) + [0, 0, 0.8])


# --------------------------------------------------------------------------- pure geometry


def test_recovery_steps_never_exceed_the_caps_and_end_exactly_at_the_target() -> None:
    rng = np.random.default_rng(0)
    v_max, omega_max = 0.02, 0.15
    for _ in range(200):
        T = _random_pose(rng)
        rotation, offset = sample_perturbation(rng, np.deg2rad(60), 0.10)
        T_tilde = perturb_pose(T, rotation, offset)
        poses = recovery_trajectory(T_tilde, T, v_max, omega_max)
        chain = np.concatenate([T_tilde[None], poses])
        steps = np.linalg.norm(np.diff(chain[:, :3, 3], axis=0), axis=1)
        turns = geodesic_angle(chain[:-1, :3, :3], chain[1:, :3, :3])
        assert steps.max() <= v_max + 1e-12 and turns.max() <= omega_max + 1e-9
        assert np.array_equal(poses[-1], T)
        total_turn = geodesic_angle(T_tilde[:3, :3], T[:3, :3])
        if len(poses) > 1:  # S is the fewest steps: one fewer would break a cap
            assert np.linalg.norm(offset) > (len(poses) - 1) * v_max or total_turn > (len(poses) - 1) * omega_max
        assert np.allclose(turns, total_turn / len(poses), atol=1e-9)  # SLERP: constant angular speed


def test_perturbations_stay_within_their_bounds() -> None:
    rng = np.random.default_rng(1)
    for _ in range(500):
        rotation, offset = sample_perturbation(rng, np.deg2rad(60), 0.10)
        assert np.linalg.norm(matrix_to_axis_angle(rotation)) <= np.deg2rad(60) + 1e-9
        assert np.linalg.norm(offset) <= 0.10 + 1e-12


def test_rotation_is_about_the_gripper_origin_and_translation_in_the_camera_frame() -> None:
    T = make_pose(axis_angle_to_matrix(np.array([0.0, 0.3, 0.0])), np.array([0.1, 0.0, 0.7]))
    R_delta = axis_angle_to_matrix(np.array([0.0, 0.0, 0.5]))
    T_tilde = perturb_pose(T, R_delta, np.array([0.0, 0.02, 0.0]))
    assert np.allclose(T_tilde[:3, 3], [0.1, 0.02, 0.7]) and np.allclose(T_tilde[:3, :3], R_delta @ T[:3, :3])


def test_recovery_chunk_is_the_recovery_then_the_delayed_demonstration() -> None:
    T = make_pose(np.eye(3), np.array([0.0, 0.0, 0.7]))
    T_tilde = make_pose(np.eye(3), np.array([0.03, 0.0, 0.7]))
    recovery = recovery_trajectory(T_tilde, T, 0.02, 0.15)
    assert len(recovery) == 2
    demo = np.arange(60, dtype=np.float32).reshape(6, 10)
    is_pad = np.array([False, False, False, False, True, True])
    chunk, pad = recovery_action_chunk(recovery, 0.05, demo, is_pad)
    assert np.allclose(chunk[0, :3], [0.015, 0, 0.7]) and np.allclose(chunk[1, :3], [0, 0, 0.7])
    assert np.all(chunk[:2, 9] == np.float32(0.05))
    assert np.array_equal(chunk[2:], demo[:4]) and pad.tolist() == [False, False, False, False, False, False]
    long = recovery_trajectory(make_pose(np.eye(3), np.array([0.2, 0, 0.7])), T, 0.02, 0.15)  # 10 steps > H
    chunk, pad = recovery_action_chunk(long, 0.05, demo, is_pad)
    assert chunk.shape == (6, 10) and not pad.any() and np.allclose(chunk[-1, 0], 0.2 - 6 * 0.02)
    short = recovery_trajectory(make_pose(np.eye(3), np.array([0.01, 0, 0.7])), T, 0.02, 0.15)
    _, pad = recovery_action_chunk(short, 0.05, demo, is_pad)
    assert pad.tolist() == [False, False, False, False, False, True]  # padding shifted by S = 1


def test_spatial_hash_agrees_with_brute_force() -> None:
    rng = np.random.default_rng(2)
    for _ in range(30):
        a = rng.uniform(0, 0.2, size=(rng.integers(1, 200), 3))
        b = rng.uniform(0, 0.2, size=(rng.integers(1, 300), 3))
        d = np.linalg.norm(a[:, None] - b[None], axis=2)
        assert any_within(a, b, 0.01) == bool((d < 0.01).any())
        assert np.array_equal(within_mask(b, a, 0.01), (d < 0.01).any(axis=0))


# --------------------------------------------------------------------------- the transform on real samples


def _parts(item: dict) -> tuple[np.ndarray, np.ndarray]:
    return item["point_cloud"].numpy().reshape(-1, 6), item["point_cloud_label"].numpy()


def test_augmented_samples_carry_exactly_the_cer_at_the_perturbed_pose(example_dataset, items) -> None:
    root, _ = example_dataset
    geometry = load_dataset_geometry(root)
    augment = ConfigDecorrelationAugment(geometry, AugmentConfig(p=1.0))
    box = geometry.workspace
    augmented = 0
    for n, item in enumerate(items):
        if not bool(item["recovery_eligible"]):
            continue
        out, outcome = augment(item, sample_rng(7, 0, n))
        if outcome.value != "augmented":
            continue
        augmented += 1
        # replay the same draws to get the accepted perturbation itself
        rng = sample_rng(7, 0, n)
        rng.uniform()
        cloud, labels = _parts(item)
        T, width = pose_from_cer(item["cer.pose"].numpy()), float(item["cer.width"])
        obstacles = augment.obstacles(cloud[labels == LABEL_SCENE, :3], cloud[labels == LABEL_CER, :3], T, width)
        perturbation = augment.propose(T, width, obstacles, rng)
        new_cloud, new_labels = _parts(out)
        expected_cer = cer_points(perturbation.T_tilde, width, geometry.design, geometry.gripper, geometry.voxel_size)
        assert np.array_equal(new_cloud[new_labels == LABEL_CER, :3], expected_cer)
        assert np.all(new_cloud[new_labels == LABEL_CER, 3:] == 0)
        assert np.array_equal(new_cloud[new_labels == LABEL_SCENE], cloud[labels == LABEL_SCENE])
        flat, packed, _ = pack_cloud(
            np.concatenate([cloud[labels == LABEL_SCENE], np.concatenate([expected_cer, np.zeros_like(expected_cer)], 1)]),
            np.concatenate([labels[labels == LABEL_SCENE], np.full(len(expected_cer), LABEL_CER)]).astype(np.uint8), len(labels), 0)
        assert np.array_equal(out["point_cloud"].numpy(), flat) and np.array_equal(new_labels, packed)
        # state = T~ and w; the chunk recovers to T_t under the caps and then follows the demonstration
        assert np.allclose(pose_from_cer(out["cer.pose"].numpy()), perturbation.T_tilde, atol=1e-6)
        assert np.array_equal(out["observation.state"].numpy()[:9], out["cer.pose"].numpy()) and float(out["cer.width"]) == width
        chunk, demo = out["action"].numpy(), item["action"].numpy()
        steps = len(perturbation.recovery)
        positions = np.concatenate([perturbation.T_tilde[None, :3, 3], chunk[:steps, :3]])
        assert np.linalg.norm(np.diff(positions, axis=0), axis=1).max() <= 0.02 + 1e-6
        if steps <= CHUNK:
            assert np.array_equal(chunk[steps - 1, :9], item["cer.pose"].numpy())
            assert np.array_equal(chunk[steps:], demo[: CHUNK - steps])
            assert np.array_equal(out["action_is_pad"].numpy()[steps:], item["action_is_pad"].numpy()[: CHUNK - steps])
        assert not out["action_is_pad"].numpy()[:steps].any() and np.all(chunk[: min(steps, CHUNK), 9] == np.float32(width))
        # never outside the workspace, never in collision with the scene (hand leftovers at T_t excepted)
        assert box.contains(positions).all() and box.contains(expected_cer).all()
        scene = cloud[labels == LABEL_SCENE, :3]
        leftovers = within_mask(scene, cloud[labels == LABEL_CER, :3], 0.01)
        gaps = np.linalg.norm(expected_cer[:, None] - scene[~leftovers][None], axis=2)
        assert gaps.min() >= 0.01
    assert augmented >= 5


def test_non_eligible_samples_are_returned_unchanged(example_dataset, items) -> None:
    augment = ConfigDecorrelationAugment(load_dataset_geometry(example_dataset[0]), AugmentConfig(p=1.0))
    others = [item for item in items if not bool(item["recovery_eligible"])]
    assert others
    for n, item in enumerate(others):
        out, outcome = augment(item, sample_rng(0, 0, n))
        assert out is item and outcome.value == "not_eligible"


def test_probability_zero_is_the_identity(example_dataset, base) -> None:
    wrapped = AugmentedDataset(base, ConfigDecorrelationAugment(load_dataset_geometry(example_dataset[0]), AugmentConfig(p=0.0)), seed=3)
    for index in (0, 1, 5):
        a, b = wrapped[index], base[index]
        assert a.keys() == b.keys()
        for key in a:
            assert (torch.equal(a[key], b[key]) if isinstance(a[key], torch.Tensor) else a[key] == b[key]), key


def _batches(dataset, workers: int) -> list[dict]:
    loader = torch.utils.data.DataLoader(dataset, batch_size=3, num_workers=workers, shuffle=False)
    return [{k: v for k, v in batch.items() if isinstance(v, torch.Tensor)} for batch in loader]


def test_dataloader_with_workers_and_a_seed_is_reproducible(example_dataset, base) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, repo_id = example_dataset
    geometry = load_dataset_geometry(root)
    eligible = np.flatnonzero(np.asarray(base.hf_dataset.with_format("numpy")["recovery_eligible"]).reshape(-1))[:6]

    def dataset(seed: int):
        fresh = LeRobotDataset(repo_id, root=root, delta_timestamps=chunk_delta_timestamps(10, CHUNK))
        return torch.utils.data.Subset(AugmentedDataset(fresh, ConfigDecorrelationAugment(geometry, AugmentConfig(p=1.0)), seed=seed), eligible.tolist())

    # workers first: lerobot keeps opened video decoders process-wide, and forked workers must not inherit them
    first, again, other = _batches(dataset(11), 2), _batches(dataset(11), 2), _batches(dataset(12), 2)
    serial = _batches(dataset(11), 0)
    for x, y, z in zip(first, again, serial):
        for key in x:
            assert torch.equal(x[key], y[key]) and torch.equal(x[key], z[key]), key
    assert any(not torch.equal(x["cer.pose"], o["cer.pose"]) for x, o in zip(first, other))
    plain = [base[int(i)]["cer.pose"] for i in eligible[:3]]
    assert not torch.equal(first[0]["cer.pose"], torch.stack(plain))  # p = 1: the samples were perturbed


# --------------------------------------------------------------------------- offline and bench


def test_offline_augment_writes_a_dataset_lerobot_loads(example_dataset, tmp_path: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, repo_id = example_dataset
    output = tmp_path / "augmented"
    summary = materialize_augmented(root, output, copies=1, seed=5, max_variants_per_episode=2)
    source = LeRobotDataset(repo_id, root=root)
    loaded = LeRobotDataset(summary.repo_id, root=output, delta_timestamps=chunk_delta_timestamps(10, CHUNK))
    assert loaded.num_episodes == 1 + summary.variant_episodes == summary.episodes and summary.variant_episodes + summary.gave_up == 2
    assert len(loaded) == summary.frames == len(source) + sum(v["frames"] for v in summary.variants)
    provenance = json.loads((output / "meta" / "ved_data.json").read_text())
    assert provenance["augmentation"]["copies"] == 1 and provenance["augmentation"]["seed"] == 5
    assert provenance["augmentation"]["source_dataset"] == str(Path(root).resolve())
    variant = summary.variants[0]
    start = int(loaded.meta.episodes["dataset_from_index"][variant["episode_index"]])
    first, steps = loaded[start], variant["recovery_steps"]
    source_row = int(source.meta.episodes["dataset_from_index"][0]) + variant["source_frame"]
    original = LeRobotDataset(repo_id, root=root, delta_timestamps=chunk_delta_timestamps(10, CHUNK))[source_row]
    assert torch.allclose(first["action"][steps - 1, :9], original["cer.pose"])
    usable = min(CHUNK - steps, int((~original["action_is_pad"]).sum()))
    assert torch.allclose(first["action"][steps: steps + usable], original["action"][:usable])
    cloud, labels = first["point_cloud"].reshape(-1, 6), first["point_cloud_label"]
    expected = cer_points(pose_from_cer(first["cer.pose"].numpy()), float(first["cer.width"]), "gripper", load_dataset_geometry(root).gripper)
    assert np.allclose(cloud[labels == LABEL_CER, :3].numpy(), expected, atol=1e-5)


def test_bench_augment_reports_milliseconds_per_sample(example_dataset) -> None:
    result = bench_augment(example_dataset[0], example_dataset[1], n_samples=30)
    assert result["ms_per_sample"] > 0 and result["n_samples"] == 30
    assert sum(result["outcomes"].values()) == 30
