"""`ved-data view`: recordings of a workspace episode and of an exported dataset, read back with rerun.

The recordings are built from the session's example workspace (`example_build`: the bundled
example through the real pipeline) and read back with rerun's own `.rrd` reader
(`rerun.chunk.RrdReader`), so what is asserted is what the viewer will load: each entity holds
data on exactly the frames the artifacts say it should, and the logged geometry lines up with
the logged camera.
"""

from __future__ import annotations

import shutil
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import torch

from ved_data import artifacts
from ved_data.errors import VedError
from ved_data.export.lerobot_features import LABEL_CER, unpack_cloud
from ved_data.geometry.camera import project_points
from ved_data.view import entities as E
from ved_data.view import resolve_episode_artifacts, view_dataset, view_episode

torch.set_num_threads(1)

EPISODE = "episode_000"
# A masked pixel's deprojection must land back inside the mask (rounding to the pixel grid).
MIN_EMBODIMENT_INSIDE_MASK = 0.99


class Recording:
    """An `.rrd` read back: per (entity, component) the frames with data, the static components,
    and the rows of chosen components by frame."""

    def __init__(self, path: Path):
        from rerun.chunk import RrdReader

        self.frames: dict[tuple[str, str], set[int]] = defaultdict(set)
        self.static: dict[str, set[str]] = defaultdict(set)
        self.rows: dict[tuple[str, str], dict[int, object]] = defaultdict(dict)
        for chunk in RrdReader(path).stream():
            batch = chunk.to_record_batch()
            names = batch.schema.names
            components = [n for n in names if ":" in n]
            if E.FRAME_TIMELINE not in names:
                for name in components:
                    self.static[chunk.entity_path].add(name)
                    self.rows[(chunk.entity_path, name)][-1] = batch.column(name)[0].as_py()
                continue
            frame = batch.column(E.FRAME_TIMELINE).to_numpy(zero_copy_only=False)
            for name in components:
                column = batch.column(name)
                present = column.is_valid().to_numpy(zero_copy_only=False)
                self.frames[(chunk.entity_path, name)] |= set(frame[present].tolist())
                for row in np.flatnonzero(present):
                    self.rows[(chunk.entity_path, name)][int(frame[row])] = column[int(row)]

    def frames_of(self, entity: str, component: str) -> set[int]:
        return self.frames.get((f"/{entity}", component), set())

    def value(self, entity: str, component: str, frame: int) -> np.ndarray:
        return np.asarray(self.rows[(f"/{entity}", component)][frame].as_py(), dtype=np.float64)


@pytest.fixture(scope="module")
def episode_recording(example_build: dict, monkeypatch_module) -> dict:
    """episode_000 recorded with no display (the default path) and the artifacts it came from."""
    workspace = Path(example_build["workspace"])
    for name in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch_module.delenv(name, raising=False)
    result = view_episode(workspace, EPISODE)
    resolved = resolve_episode_artifacts(workspace, EPISODE)
    yield {"result": result, "recording": Recording(result.rrd_path), "artifacts": resolved, "workspace": workspace}
    shutil.rmtree(workspace / "view", ignore_errors=True)


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as patch:
        yield patch


def test_headless_view_saves_to_the_workspace_view_folder(episode_recording: dict) -> None:
    result = episode_recording["result"]
    assert result.rrd_path == episode_recording["workspace"] / "view" / f"{EPISODE}.rrd"
    assert result.rrd_path.is_file() and result.rrd_path.stat().st_size > 0
    assert all(a.current for a in episode_recording["artifacts"].values()), "a fresh build is current everywhere"


def test_every_stage_is_on_the_frames_its_artifact_covers(episode_recording: dict) -> None:
    rec: Recording = episode_recording["recording"]
    paths = {stage: a.path for stage, a in episode_recording["artifacts"].items()}
    frames = artifacts.load_table(paths["ingest"] / artifacts.FRAMES_TABLE)["frame_index"]
    hands = artifacts.load_table(paths["hands"] / artifacts.LANDMARKS_TABLE)
    gripper = artifacts.load_table(paths["frames"] / artifacts.GRIPPER_TABLE)
    actions = artifacts.load_table(paths["actions"] / artifacts.ACTIONS_TABLE)
    clouds = artifacts.CloudSequence(paths["canonical"] / artifacts.CLOUDS_FILE)
    every = set(frames.tolist())
    with_hand = set(hands["frame_index"][hands["valid"]].tolist())
    with_frame = set(gripper["frame_index"][gripper["valid"]].tolist())
    kept = set(actions["frame_index"][actions["kept"]].tolist())
    assert len(every) == episode_recording["result"].frames and 0 < len(with_hand) <= len(every)
    expected = {
        (E.RGB, "EncodedImage:blob"): every,
        (E.DEPTH, "DepthImage:buffer"): every,
        (E.MASK, "SegmentationImage:buffer"): every,
        (E.EMBODIMENT_CLOUD, "Points3D:positions"): every,
        (E.LANDMARKS_2D, "Points2D:positions"): with_hand,
        (E.SKELETON_2D, "LineStrips2D:strips"): with_hand,
        (E.LANDMARKS_3D, "Points3D:positions"): with_hand,
        (E.GRIPPER_FRAME, "Transform3D:translation"): with_frame,
        (E.GRIPPER_FRAME, "TransformAxes3D:axis_length"): with_frame,
        (E.SCENE_CLOUD, "Points3D:positions"): set(clouds.frame_index.tolist()),
        (E.CER_CLOUD, "Points3D:positions"): set(clouds.frame_index.tolist()),
        (E.CANONICAL_VIEW, "EncodedImage:blob"): set(clouds.frame_index.tolist()),
        (E.ACTION_CHUNK, "LineStrips3D:strips"): kept,
        (E.CER_POSE, "Transform3D:translation"): kept,
        (E.PHASE_PLOT, "Scalars:scalars"): kept,
        (E.RECOVERY_PLOT, "Scalars:scalars"): kept,
    }
    for (entity, component), frame_set in expected.items():
        assert rec.frames_of(entity, component) == frame_set, (entity, component)
    for entity, component in [
        (E.CAMERA, "Pinhole:image_from_camera"), (E.WORLD, "ViewCoordinates:xyz"), (E.WORKSPACE_BOX, "Boxes3D:half_sizes"),
        (E.TRAJECTORY_RAW, "LineStrips3D:strips"), (E.TRAJECTORY_FILTERED, "LineStrips3D:strips"),
    ]:
        assert component in rec.static[f"/{entity}"], (entity, component)


def test_logged_geometry_matches_the_artifacts_and_lines_up_with_the_camera(episode_recording: dict) -> None:
    rec: Recording = episode_recording["recording"]
    paths = {stage: a.path for stage, a in episode_recording["artifacts"].items()}
    from ved_data.capture import CaptureMeta

    intrinsics = CaptureMeta.model_validate_json((paths["ingest"] / artifacts.CAPTURE_COPY).read_text()).camera.intrinsics()
    pinhole = np.asarray(rec.rows[(f"/{E.CAMERA}", "Pinhole:image_from_camera")][-1], dtype=np.float64)
    assert np.allclose(pinhole.reshape(3, 3).T, intrinsics.matrix), "rerun stores the 3×3 column-major"
    masks = artifacts.load_masks(paths["masks"] / artifacts.MASKS_FILE)
    clouds = artifacts.CloudSequence(paths["canonical"] / artifacts.CLOUDS_FILE)
    actions = artifacts.load_table(paths["actions"] / artifacts.ACTIONS_TABLE)
    frame = int(clouds.frame_index[len(clouds) // 2])
    removed = rec.value(E.EMBODIMENT_CLOUD, "Points3D:positions", frame)
    assert len(removed) > 100
    uv, _ = project_points(removed, intrinsics)
    u, v = np.rint(uv).astype(int).T
    assert masks[frame][v, u].mean() >= MIN_EMBODIMENT_INSIDE_MASK
    points, labels = clouds[len(clouds) // 2]
    cer = rec.value(E.CER_CLOUD, "Points3D:positions", frame)
    assert np.allclose(cer, points[labels == LABEL_CER, :3], atol=1e-6)
    chunk = rec.value(E.ACTION_CHUNK, "Points3D:positions", frame)
    assert len(chunk) == min(E.CHUNK_LENGTH, int(actions["kept"][frame:].sum()))
    assert np.allclose(chunk[0], actions["action_cam"][frame, :3], atol=1e-6)


def test_stage_filter_and_bad_requests(example_build: dict, tmp_path: Path) -> None:
    workspace = Path(example_build["workspace"])
    result = view_episode(workspace, 1, stages=["hands"], save=tmp_path / "hands.rrd")
    assert result.name == "episode_001"
    rec = Recording(result.rrd_path)
    assert rec.frames_of(E.LANDMARKS_2D, "Points2D:positions")
    assert not rec.frames_of(E.RGB, "EncodedImage:blob") and not rec.frames_of(E.SCENE_CLOUD, "Points3D:positions")
    with pytest.raises(VedError, match="cannot view stage"):
        view_episode(workspace, 0, stages=["export"], save=tmp_path / "x.rrd")
    with pytest.raises(VedError, match="no episode 'episode_999'"):
        view_episode(workspace, "episode_999", save=tmp_path / "x.rrd")


def test_dataset_view_logs_the_exported_frames_in_3d(example_build: dict, tmp_path: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset_path = example_build["result"].dataset_path
    summary = example_build["result"].summary
    result = view_dataset(dataset_path, episode_index=1, save=tmp_path / "dataset.rrd")
    dataset = LeRobotDataset(summary["repo_id"], root=dataset_path, episodes=[1])
    assert result.frames == len(dataset) == dataset.meta.episodes[1]["length"]
    rec = Recording(result.rrd_path)
    frames = set(range(len(dataset)))
    for entity, component in [
        (E.RGB, "EncodedImage:blob"), (E.SCENE_CLOUD, "Points3D:positions"), (E.CER_CLOUD, "Points3D:positions"),
        (E.CER_POSE, "Transform3D:translation"), (E.ACTION_CHUNK, "LineStrips3D:strips"),
        (E.PHASE_PLOT, "Scalars:scalars"), (E.RECOVERY_PLOT, "Scalars:scalars"),
    ]:
        assert rec.frames_of(entity, component) == frames, (entity, component)
    item = dataset[3]
    points, labels = unpack_cloud(item["point_cloud"].numpy(), item["point_cloud_label"].numpy())
    assert np.allclose(rec.value(E.CER_CLOUD, "Points3D:positions", 3), points[labels == LABEL_CER, :3], atol=1e-6)
    assert np.allclose(rec.value(E.CER_POSE, "Transform3D:translation", 3), item["cer.pose"].numpy()[:3], atol=1e-6)
    with pytest.raises(VedError, match="no episode 7"):
        view_dataset(dataset_path, episode_index=7, save=tmp_path / "bad.rrd")
