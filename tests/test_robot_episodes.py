"""Teleoperated robot episodes in from a LeRobot dataset, out as a ved-data dataset that lerobot merges with
a human one, and that the live canonicalizer reproduces frame by frame from the joints alone.

The robot source is a real LeRobot dataset written by lerobot's own writer: six 10 fps frames of
the real TUM desk capture with the Panda rendered in along a short reach-and-close trajectory
(colour video, lerobot's lossless depth video in mm, the URDF's joint positions as
`observation.state`): what a teleoperated Franka recording with a depth camera holds.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import ONE_EPISODE_NUM_POINTS
from ved_data.bench.deploy import DESK_INTRINSICS, DESK_WORKSPACE, PANDA_ON_DESK_JOINTS, desk_frame, panda_on_desk_extrinsics
from ved_data.deploy import LiveCanonicalizer
from ved_data.recipe import WorkspaceSection, load_recipe
from ved_data.robot import RobotEmbodiment, RobotModel
from ved_data.robot.composite import composite_robot
from ved_data.robot.episodes import (
    RobotDatasetError,
    RobotSource,
    episode_robot_background,
    import_robot_dataset,
    open_robot_dataset,
    read_robot_episode,
)

FRAMES = 6


def _trajectory() -> np.ndarray:
    q = np.repeat(PANDA_ON_DESK_JOINTS[None], FRAMES, axis=0)
    q[:, 0] += np.linspace(0.0, 0.15, FRAMES)  # swing
    q[:, 3] += np.linspace(0.0, 0.2, FRAMES)  # reach
    q[:, -1] = np.linspace(0.04, 0.01, FRAMES)  # close the fingers
    return q


@pytest.fixture(scope="module")
def robot_source(tmp_path_factory) -> RobotSource:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    color, depth = desk_frame()
    visual = RobotModel("example-robot-data:panda", "visual")
    names = list(visual.joint_names)
    root = tmp_path_factory.mktemp("robot-src") / "franka_teleop"
    features = {
        "observation.images.cam": {"dtype": "video", "shape": (480, 640, 3), "names": ["height", "width", "channels"]},
        "observation.images.cam_depth": {"dtype": "video", "shape": (480, 640, 1), "names": ["height", "width", "channels"],
                                         "info": {"is_depth_map": True}},
        "observation.state": {"dtype": "float32", "shape": (len(names),), "names": names},
        "action": {"dtype": "float32", "shape": (len(names),), "names": names},
    }
    dataset = LeRobotDataset.create(repo_id="lab/franka_teleop", fps=10, features=features, root=root, use_videos=True)
    joints = _trajectory()
    for t, q in enumerate(joints):
        scene = composite_robot(color, depth, DESK_INTRINSICS, visual, q, panda_on_desk_extrinsics(), "panda_link0")
        dataset.add_frame({
            "observation.images.cam": scene.color,
            "observation.images.cam_depth": np.round(scene.depth_m * 1000).astype(np.uint16)[:, :, None],
            "observation.state": q.astype(np.float32),
            "action": joints[min(t + 1, FRAMES - 1)].astype(np.float32),
            "task": "reach the desk",
        })
    dataset.save_episode()
    dataset.finalize()
    return RobotSource(root, "lab/franka_teleop")


@pytest.fixture(scope="module")
def imported(robot_source, tmp_path_factory):
    recipe = load_recipe("pour_balls")
    recipe = recipe.model_copy(update={
        "workspace": WorkspaceSection(min=DESK_WORKSPACE.min, max=DESK_WORKSPACE.max),
        "export": recipe.export.model_copy(update={"num_points": ONE_EPISODE_NUM_POINTS}),
    })
    robot = RobotEmbodiment()
    output = tmp_path_factory.mktemp("robot-out") / "robot_ds"
    summary = import_robot_dataset(robot_source, output, recipe, DESK_INTRINSICS, panda_on_desk_extrinsics(), robot=robot)
    return output, summary, robot


def test_robot_dataset_imports_with_the_human_features(imported, one_episode_dataset) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    output, summary, robot = imported
    assert summary["frames"] == FRAMES and summary["episodes"] == 1
    robot_ds = LeRobotDataset(summary["repo_id"], root=output)
    human_root, human_repo = one_episode_dataset
    human_ds = LeRobotDataset(human_repo, root=human_root)
    shapes = lambda ds: {k: tuple(v["shape"]) for k, v in ds.meta.features.items()}  # noqa: E731
    assert shapes(robot_ds) == shapes(human_ds)
    columns = robot_ds.hf_dataset.with_format("numpy")[:]
    widths = np.asarray(columns["cer.width"]).reshape(-1)
    np.testing.assert_allclose(widths, 2 * _trajectory()[:, -1], atol=1e-6)  # the fingers close
    labels = np.asarray(columns["point_cloud_label"])
    assert ((labels == 2).sum(axis=1) > 0).all() and ((labels == 1).sum(axis=1) > 1000).all()
    actions, states = np.asarray(columns["action"]), np.asarray(columns["observation.state"])
    np.testing.assert_allclose(actions[:-1], states[1:], atol=1e-6)  # absolute next-pose actions, as for humans


def test_live_canonicalizer_reproduces_the_robot_export_from_joints(imported, robot_source) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    output, summary, robot = imported
    source = open_robot_dataset(robot_source)
    episode = read_robot_episode(source, robot_source, 0)
    T_cam_base = panda_on_desk_extrinsics()
    masks = np.stack([robot.mask(robot.frame(q, T_cam_base), DESK_INTRINSICS, d) for q, d in zip(episode.joints, episode.depths)])
    background, seen = episode_robot_background(episode.colors, masks)
    live = LiveCanonicalizer.from_dataset(output, DESK_INTRINSICS, "mask_cer", robot=robot, background=background, seen=seen)
    columns = LeRobotDataset(summary["repo_id"], root=output).hf_dataset.with_format("numpy")[:]
    for t in (0, FRAMES - 1):
        out = live(episode.colors[t], episode.depths[t], episode.joints[t], T_cam_base=T_cam_base, seed=t)
        for key in ("point_cloud", "point_cloud_label", "cer.pose", "cer.width", "observation.state"):
            np.testing.assert_array_equal(out[key], np.asarray(columns[key][t]).astype(out[key].dtype), err_msg=key)


def test_robot_and_human_datasets_merge_with_lerobot(imported, one_episode_dataset, tmp_path) -> None:
    from lerobot.datasets.aggregate import aggregate_datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    output, summary, _ = imported
    human_root, human_repo = one_episode_dataset
    merged_root = tmp_path / "merged"
    aggregate_datasets([human_repo, summary["repo_id"]], "ved-data/human_and_robot", roots=[human_root, output], aggr_root=merged_root)
    merged = LeRobotDataset("ved-data/human_and_robot", root=merged_root)
    human = LeRobotDataset(human_repo, root=human_root)
    assert merged.meta.total_episodes == 2
    assert merged.meta.total_frames == human.meta.total_frames + FRAMES
    robot_first = merged[human.meta.total_frames]  # the robot episode's first frame, video decoded
    robot_ds = LeRobotDataset(summary["repo_id"], root=output)
    np.testing.assert_array_equal(robot_first["point_cloud"].numpy(), robot_ds[0]["point_cloud"].numpy())
    assert robot_first["task"] == load_recipe("pour_balls").task.description  # the recipe's task string, as for humans
    assert merged[0]["observation.images.cam"].shape == robot_first["observation.images.cam"].shape


def test_a_source_without_depth_is_one_clear_error(robot_source) -> None:
    with pytest.raises(RobotDatasetError, match="lacks observation.images.cam_ir"):
        open_robot_dataset(RobotSource(robot_source.root, robot_source.repo_id, depth_key="observation.images.cam_ir"))


def test_processor_step_in_a_lerobot_pipeline_matches_the_export(imported, robot_source, tmp_path) -> None:
    """A LeRobot robot observation (`cam`, `cam_depth` mm, `<joint>.pos`) through lerobot's own
    `RobotProcessorPipeline` with the step comes out as the imported dataset's first frame."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.processor import RobotProcessorPipeline
    from lerobot.processor.converters import observation_to_transition, transition_to_observation

    from ved_data.deploy.processor import CanonicalizeObservationStep

    output, summary, robot = imported
    source = open_robot_dataset(robot_source)
    episode = read_robot_episode(source, robot_source, 0)
    step = CanonicalizeObservationStep(dataset=str(output), mode="cer_only", T_cam_base=panda_on_desk_extrinsics().tolist())
    pipeline = RobotProcessorPipeline(steps=[step], to_transition=observation_to_transition, to_output=transition_to_observation)
    observation = {"cam": episode.colors[0], "cam_depth": np.round(episode.depths[0] * 1000).astype(np.uint16)[:, :, None]}
    observation.update({f"{name}.pos": float(q) for name, q in zip(robot.model.joint_names, episode.joints[0])})
    out = pipeline(observation)
    assert "cam" not in out and "cam_depth" not in out
    columns = LeRobotDataset(summary["repo_id"], root=output).hf_dataset.with_format("numpy")[:]
    for key in ("cer.pose", "cer.width", "observation.state"):  # cer_only keeps the arm: compare the state
        np.testing.assert_array_equal(out[key], np.asarray(columns[key][0]).astype(np.float32), err_msg=key)
    assert (out["point_cloud_label"] == 2).sum() == (np.asarray(columns["point_cloud_label"][0]) == 2).sum()
    assert step.get_config()["mode"] == "cer_only"
    from lerobot.configs.types import FeatureType, PipelineFeatureType, PolicyFeature

    described = step.transform_features({PipelineFeatureType.OBSERVATION: {"cam": PolicyFeature(FeatureType.VISUAL, (3, 480, 640))}})
    observed = described[PipelineFeatureType.OBSERVATION]
    assert "cam" not in observed and observed["point_cloud"].shape == (ONE_EPISODE_NUM_POINTS * 6,)
    assert observed["observation.images.cam"] == PolicyFeature(FeatureType.VISUAL, (3, 480, 640))
    with pytest.raises(Exception, match="panda_joint1.pos"):
        pipeline({"cam": observation["cam"], "cam_depth": observation["cam_depth"]})
    # a saved pipeline names the step by its registry name and rebuilds it with the same config
    pipeline.name = "ved_canonicalize"
    pipeline.save_pretrained(tmp_path / "pipeline")
    loaded = RobotProcessorPipeline.from_pretrained(tmp_path / "pipeline", config_filename="ved_canonicalize.json",
                                                    to_transition=observation_to_transition, to_output=transition_to_observation)
    assert loaded.steps[0].get_config() == step.get_config()
    np.testing.assert_array_equal(loaded(observation)["cer.pose"], out["cer.pose"])


def test_example_runs_a_policy_on_recorded_frames(imported, robot_source) -> None:
    import importlib.util

    from conftest import REPO_ROOT

    spec = importlib.util.spec_from_file_location("deploy_policy", REPO_ROOT / "examples" / "deploy_policy.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    output, summary, _ = imported
    actions = example.run(output, robot_source.root, panda_on_desk_extrinsics(), "ved_data.reference_policies:cer_following", limit=3)
    assert len(actions) == 3 and all(a.shape == (10,) and np.isfinite(a).all() for a in actions)
    # the CER-following reference policy, fitted on the imported episode, finds each frame's own next pose
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    stored = np.asarray(LeRobotDataset(summary["repo_id"], root=output).hf_dataset.with_format("numpy")[:]["action"])
    np.testing.assert_allclose(np.stack(actions), stored[:3], atol=1e-5)


def test_robot_import_command(robot_source, tmp_path) -> None:
    import json

    from typer.testing import CliRunner

    from ved_data_cli.app import app

    (tmp_path / "camera.json").write_text(json.dumps({"width": 640, "height": 480, "fx": DESK_INTRINSICS.fx, "fy": DESK_INTRINSICS.fy,
                                                      "cx": DESK_INTRINSICS.cx, "cy": DESK_INTRINSICS.cy}))
    (tmp_path / "T.json").write_text(json.dumps(panda_on_desk_extrinsics().tolist()))
    args = ["robot-import", str(robot_source.root), "--output", str(tmp_path / "out"), "--camera", str(tmp_path / "camera.json"),
            "--extrinsics", str(tmp_path / "T.json"), "--set", "export.num_points=1024",
            "--set", f"workspace.min={list(DESK_WORKSPACE.min)}", "--set", f"workspace.max={list(DESK_WORKSPACE.max)}"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert f"frames: {FRAMES}" in result.output
    again = CliRunner().invoke(app, args)  # the output now exists: a VedError, which `main` prints as one line
    assert again.exit_code == 1 and isinstance(again.exception, RobotDatasetError) and "not empty" in str(again.exception)
