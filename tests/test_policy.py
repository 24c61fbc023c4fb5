"""The reference point-cloud policy `ved_pointnet`: trained by `lerobot-train`, loaded back, diagnosed,
trained with augmentation through lerobot's loop, and the CER-free view the augmentation re-draws on."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from ved_data.augment import AugmentConfig, load_dataset_geometry, pose_from_cer
from ved_data.augment.config import chunk_delta_timestamps
from ved_data.augment.render import cer_footprint, chw_float_to_hwc_uint8
from ved_data.augment.transform import AugmentOutcome, ConfigDecorrelationAugment
from ved_data.cer import cer_points

torch.set_num_threads(1)
STEPS = 3  # a few optimizer steps: the tests check the plumbing, the EFR bench checks learning


def _train_args(root: Path, repo_id: str, output: Path, steps: int = STEPS) -> list[str]:
    return [
        "--policy.type=ved_pointnet", f"--dataset.repo_id={repo_id}", f"--dataset.root={root}",
        "--policy.push_to_hub=false", "--policy.device=cpu", "--policy.max_points=1024",
        "--policy.point_hidden_dims=[32,64]", "--policy.head_hidden_dim=64",
        f"--steps={steps}", "--batch_size=4", "--num_workers=0", f"--save_freq={steps}", "--log_freq=1",
        "--wandb.enable=false", "--seed=0", f"--output_dir={output}",
    ]


@pytest.fixture(scope="module")
def checkpoint(one_episode_dataset, tmp_path_factory) -> Path:
    """`lerobot-train --policy.type=ved_pointnet` (the real console script, a separate process), a few steps."""
    root, repo_id = one_episode_dataset
    output = tmp_path_factory.mktemp("ved-pointnet") / "run"
    script = Path(sys.executable).with_name("lerobot-train")
    command = [str(script), "--policy.discover_packages_path=ved_data.policy", *_train_args(root, repo_id, output)]
    done = subprocess.run(command, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    model = output / "checkpoints" / "last" / "pretrained_model"
    assert (model / "config.json").is_file() and (model / "model.safetensors").is_file()
    return model


@pytest.fixture(scope="module")
def background_dataset(one_episode_dataset, request) -> tuple[Path, str]:
    """The same episode exported with --with-background (only canonical + export re-run; other repo id)."""
    from ved_data import api
    from ved_data.stages.base import RunOptions

    from conftest import ONE_EPISODE_NUM_POINTS

    workspace = Path(request.config.cache.mkdir("ved_data_one_episode")) / "ws"
    options = RunOptions(with_background=True, repo_id="ved-data/pour_balls_background")
    result = api.canonicalize(workspace, options, [f"export.num_points={ONE_EPISODE_NUM_POINTS}"])
    return result.dataset_path, result.summary["repo_id"]


def _load(model: Path):
    import ved_data.policy  # noqa: F401  registers the type (what --policy.discover_packages_path does)
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    config = PreTrainedConfig.from_pretrained(str(model))
    policy = get_policy_class(config.type).from_pretrained(str(model), config=config)
    pre, post = make_pre_post_processors(config, pretrained_path=str(model))
    return config, policy.eval(), pre, post


def _observation(item: dict) -> dict:
    keys = ("point_cloud", "point_cloud_label", "observation.state")
    return {**{k: item[k][None] for k in keys}, "task": [item["task"]]}


# --------------------------------------------------------------------------- (a) lerobot-train, checkpoint


def test_lerobot_train_writes_a_checkpoint_that_loads_back_and_reads_the_cloud(checkpoint, one_episode_dataset) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from safetensors.torch import load_file

    config, policy, pre, post = _load(checkpoint)
    assert config.type == "ved_pointnet" and type(policy).__name__ == "VedPointNetPolicy"
    assert list(config.input_features) == [] and tuple(config.point_hidden_dims) == (32, 64)  # camera views dropped
    saved = load_file(str(checkpoint / "model.safetensors"))
    assert set(saved) == set(policy.state_dict()) and all(torch.equal(saved[k], v) for k, v in policy.state_dict().items())
    training = json.loads((checkpoint.parent / "training_state" / "training_step.json").read_text())
    assert training["step"] == STEPS

    root, repo_id = one_episode_dataset
    item = LeRobotDataset(repo_id, root=root)[5]
    with torch.no_grad():
        chunk = post(policy.predict_action_chunk(pre(_observation(item))))
    assert chunk.shape == (1, 20, 10) and torch.isfinite(chunk).all()
    # The cloud reaches the policy through lerobot's processors: moving it moves the prediction.
    moved = dict(item, point_cloud=(item["point_cloud"].reshape(-1, 6) + torch.tensor([0.05, 0, 0, 0, 0, 0])).reshape(-1))
    with torch.no_grad():
        other = post(policy.predict_action_chunk(pre(_observation(moved))))
    assert not torch.allclose(chunk, other)
    without = pre({"observation.state": item["observation.state"][None], "task": [item["task"]]})
    with pytest.raises(KeyError, match="point_cloud"):
        policy.predict_action_chunk(without)


# --------------------------------------------------------------------------- (b) diagnose a real checkpoint


def test_diagnose_runs_end_to_end_on_the_trained_checkpoint(checkpoint, one_episode_dataset, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from ved_data_cli.app import app

    output = tmp_path / "efr.json"
    result = CliRunner().invoke(app, [
        "diagnose", str(one_episode_dataset[0]), "--policy", str(checkpoint), "--pairs", "4",
        "--phase-pairs", "0>2,2>0,0>4", "--rgb", "none", "--output", str(output),
    ])
    assert result.exit_code == 0, result.output
    assert "approach" in result.output and "transport" in result.output
    report = json.loads(output.read_text())
    assert [(p["phase_i"], p["phase_j"]) for p in report["pairs"]] == [(0, 2), (2, 0), (0, 4)]
    for pair in report["pairs"]:
        assert 1 <= pair["n"] <= 4 and len(pair["pairs"]) == pair["n"]
        assert 0.0 <= pair["efr"] <= 1.0 and pair["efr"] * pair["n"] == pytest.approx(round(pair["efr"] * pair["n"]))
        assert np.isfinite([pair["mean_delta_g"], pair["mean_g_e"], pair["mean_g_t"]]).all()
        assert pair["sanity_mean_d_task"] >= 0 and pair["sanity_mean_d_embodiment"] >= 0
    assert 0.0 <= report["efr_overall"] <= 1.0


# --------------------------------------------------------------------------- augmentation in lerobot's loop


def test_split_augment_args_keeps_lerobot_arguments_and_checks_names() -> None:
    from ved_data.augment import AugmentError
    from ved_data.policy.train import split_augment_args

    config, seed, rest = split_augment_args(["--augment.p=1", "--steps=3", "--augment.seed", "7", "--augment.max_rotation_deg=30"])
    assert (config.p, config.max_rotation_deg, seed, rest) == (1.0, 30.0, 7, ["--steps=3"])
    with pytest.raises(AugmentError, match="unknown --augment"):
        split_augment_args(["--augment.prob=1"])


def test_lerobot_training_loop_trains_on_augmented_samples(background_dataset, tmp_path: Path, monkeypatch) -> None:
    from ved_data.policy import augmented_training, train

    built: list = []
    original = augmented_training.TrainingAugmentedDataset.__init__

    def spy(self, *args, **kwargs):
        original(self, *args, **kwargs)
        built.append(self)

    monkeypatch.setattr(augmented_training.TrainingAugmentedDataset, "__init__", spy)
    root, repo_id = background_dataset
    output = tmp_path / "run"
    train.main(["--augment.p=1", "--augment.seed=0", *_train_args(root, repo_id, output, steps=2)])
    assert (output / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
    (dataset,) = built
    assert dataset.outcomes[AugmentOutcome.AUGMENTED.value] > 0  # lerobot's loop read augmented samples
    assert sum(dataset.outcomes.values()) >= 8  # 2 steps x batch 4
    # The CER-free view is consumed by the re-rendering, never given to the policy as a camera.
    background_key = dataset.augment.background_key
    assert background_key in dataset.base.meta.features and background_key not in dataset.meta.features
    config = json.loads((output / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert config["type"] == "ved_pointnet"


def test_each_read_of_a_sample_draws_a_new_perturbation(background_dataset) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from ved_data.policy.augmented_training import TrainingAugmentedDataset

    root, repo_id = background_dataset
    base = LeRobotDataset(repo_id, root=root, delta_timestamps=chunk_delta_timestamps(10, 20))
    augment = ConfigDecorrelationAugment(load_dataset_geometry(root), AugmentConfig(p=1.0))
    eligible = int(np.flatnonzero(np.asarray(base.hf_dataset.with_format("numpy")["recovery_eligible"]).reshape(-1))[0])
    first, second = TrainingAugmentedDataset(base, augment, seed=0), TrainingAugmentedDataset(base, augment, seed=0)
    reads = [first[eligible]["cer.pose"] for _ in range(2)]
    assert not torch.equal(reads[0], reads[1])  # a fresh draw per read ("repeated resampling")
    assert torch.equal(second[eligible]["cer.pose"], reads[0])  # ... reproducibly from the seed
    assert augment.background_key not in first[eligible]


# --------------------------------------------------------------------------- (c) --with-background


def test_with_background_lets_the_wrapper_redraw_the_cer_at_the_perturbed_pose_only(background_dataset) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, repo_id = background_dataset
    geometry = load_dataset_geometry(root)
    image_key = f"observation.images.{geometry.camera_key}"
    base = LeRobotDataset(repo_id, root=root, delta_timestamps=chunk_delta_timestamps(10, 20))
    assert f"{image_key}_background" in base.meta.features
    augment = ConfigDecorrelationAugment(geometry, AugmentConfig(p=1.0))
    eligible = np.flatnonzero(np.asarray(base.hf_dataset.with_format("numpy")["recovery_eligible"]).reshape(-1))
    checked = 0
    for row in eligible[:6]:
        item = base[int(row)]
        out, outcome = augment(item, np.random.default_rng(int(row)))
        if outcome is not AugmentOutcome.AUGMENTED:
            continue
        cer_t = cer_points(pose_from_cer(item["cer.pose"].numpy()), float(item["cer.width"]), geometry.design, geometry.gripper, geometry.voxel_size)
        cer_tilde = cer_points(pose_from_cer(out["cer.pose"].numpy()), float(out["cer.width"]), geometry.design, geometry.gripper, geometry.voxel_size)
        at_t = cer_footprint(cer_t, geometry.intrinsics, geometry.voxel_size, grow_px=0)
        at_tilde = cer_footprint(cer_tilde, geometry.intrinsics, geometry.voxel_size, grow_px=0)
        only_t = at_t & ~cer_footprint(cer_tilde, geometry.intrinsics, geometry.voxel_size, grow_px=2)
        view = chw_float_to_hwc_uint8(out[image_key]).astype(int)
        original = chw_float_to_hwc_uint8(item[image_key]).astype(int)
        background = chw_float_to_hwc_uint8(item[f"{image_key}_background"]).astype(int)
        assert at_tilde.sum() > 20 and only_t.sum() > 20
        assert (view[at_tilde] == 0).all()  # the CER at T̃, drawn black
        assert np.array_equal(view[only_t], background[only_t])  # at T: the CER-free view, nothing drawn
        # ... which is not what the exported view shows there (its CER, dark), so the check can fail.
        assert original[only_t].mean() < background[only_t].mean() - 20
        checked += 1
    assert checked >= 2


# --------------------------------------------------------------------------- (d) the bench's generated task


def test_efr_task_is_a_ved_data_dataset_whose_cer_configuration_tracks_progress(tmp_path: Path) -> None:
    from ved_data.bench.efr_task import CLOSED_WIDTH_M, OPEN_WIDTH_M, EfrTaskConfig, write_task_dataset
    from ved_data.export.frame_table import load_frame_table
    from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE

    root = write_task_dataset(tmp_path / "task", "local/efr_task", EfrTaskConfig(episodes=2, seed=3, num_points=3072))
    table = load_frame_table(root, "local/efr_task")
    geometry = load_dataset_geometry(root)  # what augmentation and the diagnostic read
    assert geometry.design == "gripper" and geometry.num_points == 3072
    for episode in (0, 1):
        rows = table.episode_rows(episode)
        phase = table.phase[rows]
        assert (np.diff(phase) >= 0).all() and set(phase.tolist()) == {0, 1, 2, 3, 4}
        assert np.array_equal(table.eligible[rows], np.isin(phase, (0, 4)))
        np.testing.assert_allclose(table.actions[rows[:-1]], table.states[rows[1:]], atol=1e-6)  # a_t = s_{t+1}
        width = table.cer_width[rows]
        assert np.allclose(width[phase == 0], OPEN_WIDTH_M) and np.allclose(width[phase == 2], CLOSED_WIDTH_M)
        for row in rows[phase == 2]:  # in transport the cube travels between the fingers
            cube = table.clouds[row, table.labels[row] == LABEL_SCENE, :3]
            cube = cube[cube[:, 2] < 0.99]  # above the table plane
            assert np.linalg.norm(cube.mean(axis=0) - table.cer_pose[row, :3]) < 0.01
        cer = table.clouds[rows[0], table.labels[rows[0]] == LABEL_CER, :3]
        expected = cer_points(pose_from_cer(table.cer_pose[rows[0]]), float(table.cer_width[rows[0]]), "gripper")
        np.testing.assert_allclose(cer, expected, atol=1e-6)


def test_efr_task_tap_variant_keeps_the_cube_and_shows_progress_by_colour_only() -> None:
    from ved_data.bench.efr_task import episode_trajectory
    from ved_data.retarget.phases import Phase

    carry, tap = (episode_trajectory(np.random.default_rng(5), variant) for variant in ("carry", "tap"))
    np.testing.assert_array_equal(carry["T"], tap["T"])  # same gripper motion, same configuration cue
    assert np.ptp(tap["cube"], axis=0).max() == 0 and np.ptp(carry["cube"], axis=0).max() > 0.05
    np.testing.assert_array_equal(tap["touched"], tap["phase"] >= Phase.TRANSPORT)
    with pytest.raises(ValueError, match="variant"):
        episode_trajectory(np.random.default_rng(5), "push")


def test_efr_task_subtle_variant_shows_progress_by_the_configuration_more_than_by_the_scene(tmp_path: Path) -> None:
    """`subtle` (the bench's default): nearly fixed layout, ≈ 2 cm moves, a small bar half hidden while held, a 2 cm grasp."""
    from ved_data.bench.efr_task import SUBTLE_LAYOUT, EfrTaskConfig, _table, episode_trajectory, object_template, write_task_dataset
    from ved_data.export.frame_table import load_frame_table
    from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE
    from ved_data.geometry.rotations import pose_to_action
    from ved_data.retarget.phases import Phase

    layout = SUBTLE_LAYOUT
    rng = np.random.default_rng(0)
    episodes = [episode_trajectory(rng, "subtle") for _ in range(24)]
    assert np.ptp([e["cube"][0] for e in episodes], axis=0).max() <= 0.04  # every episode's object within ±2 cm
    # The demonstrations' shortcut: the velocity of the nearest training configuration (pose + width)
    # predicts a held-out frame's next position to a fraction of one step.
    def states(e):
        s = pose_to_action(e["T"], e["width"])
        return s, np.concatenate([s[1:], s[-1:]])
    weights = np.r_[np.ones(3), np.full(6, 0.06), np.ones(1)]  # metres, rotation scaled as the diagnostic's λ_R
    train_s, train_a = (np.concatenate(x) for x in zip(*(states(e) for e in episodes[:20])))
    test_s, test_a = (np.concatenate(x) for x in zip(*(states(e) for e in episodes[20:])))
    nearest = np.argmin(np.linalg.norm((test_s[:, None] - train_s[None]) * weights, axis=-1), axis=1)
    predicted = test_s[:, :3] + train_a[nearest, :3] - train_s[nearest, :3]
    step = np.linalg.norm(test_a[:, :3] - test_s[:, :3], axis=1)
    moving = step > 1e-3
    assert 0.015 < np.median(step[moving]) < 0.025  # ≈ the recovery's 2 cm per step
    assert np.median(np.linalg.norm(predicted - test_a[:, :3], axis=1)[moving]) < 0.25 * np.median(step[moving])

    # The transport passes within the augmentation's reach of the approach (`away`: mostly beyond it).
    from ved_data.augment.config import DEFAULT_MAX_TRANSLATION_M
    from ved_data.diagnose.metrics import action_distance

    def transport_to_approach(variant: str) -> float:
        medians = []
        for seed in range(8):
            e = episode_trajectory(np.random.default_rng(seed), variant)
            s = pose_to_action(e["T"], e["width"])
            near = action_distance(s[e["phase"] == Phase.TRANSPORT][:, None], s[e["phase"] == Phase.APPROACH][None]).min(axis=1)
            medians.append(np.median(near))
        return float(np.median(medians))
    assert transport_to_approach("subtle") < DEFAULT_MAX_TRANSLATION_M < transport_to_approach("away")

    root = write_task_dataset(tmp_path / "subtle", "local/subtle", EfrTaskConfig(episodes=1, seed=0, variant="subtle"))
    table = load_frame_table(root, "local/subtle")
    assert load_dataset_geometry(root).num_points == layout.num_points
    rows, phase = table.episode_rows(0), table.phase[table.episode_rows(0)]
    width = table.cer_width[rows]
    assert np.allclose(width[phase == Phase.APPROACH] - width[phase == Phase.TRANSPORT].mean(), 0.02)  # the grasp closes by 2 cm
    template = object_template(layout)
    n_table, n_object, n_lower = len(_table(layout)[0]), len(template), int(np.count_nonzero(template[:, 2] >= 0))
    carried = episode_trajectory(np.random.default_rng(0), "subtle")["carried"]  # the written episode's draws
    assert carried[phase == Phase.TRANSPORT].all() and n_lower < 0.7 * n_object
    for row, held in zip(rows, carried):
        scene = table.clouds[row, table.labels[row] == LABEL_SCENE, :3]
        assert np.count_nonzero(table.labels[row] == LABEL_CER) == 360  # nothing subsampled away
        assert len(scene) == n_table + (n_lower if held else n_object)
        if held:  # only the bar's lower half, under the fingers
            bar = scene[n_table:]
            assert bar[:, 2].min() > table.cer_pose[row, 2] - 0.003


def test_bench_efr_json_reports_both_arms_per_phase_pair() -> None:
    """`ved-data bench efr --json`, tiny (2 episodes, 2 steps per arm): the last line is the figures' JSON object."""
    from typer.testing import CliRunner

    from ved_data_cli.app import app

    result = CliRunner().invoke(app, ["bench", "efr", "--train-episodes", "2", "--val-episodes", "1", "--steps", "2", "--pairs", "2", "--json"])
    assert result.exit_code == 0, result.output
    figures = json.loads(result.output.strip().splitlines()[-1])
    assert figures["config"]["task_variant"] == "subtle"
    assert set(figures["efr_no_aug"]) == set(figures["efr_aug"]) and "approach>transport" in figures["efr_no_aug"]
    for tag in ("no_aug", "aug"):
        for pair, efr in figures[f"efr_{tag}"].items():
            n = figures[f"efr_n_{tag}"][pair]
            assert 1 <= n <= 2 and 0.0 <= efr <= 1.0 and efr * n == pytest.approx(round(efr * n))
            assert set(figures[f"gains_{tag}"][pair]) == {"mean_g_e", "mean_g_t", "sanity_mean_d_task", "sanity_mean_d_embodiment"}
        assert figures[f"val_action_error_{tag}"] > 0 and figures[f"train_seconds_{tag}"] > 0
    drop = figures["efr_no_aug"]["approach>transport"] - figures["efr_aug"]["approach>transport"]
    assert figures["efr_drop_approach>transport"] == pytest.approx(drop)
    ratio = figures["val_action_error_aug"] / figures["val_action_error_no_aug"]
    assert figures["val_action_error_ratio_aug_over_no_aug"] == pytest.approx(ratio)
    assert figures["goal_met"] == (drop >= 0.2 and ratio <= 1.10)
