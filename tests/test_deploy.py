"""The live canonicalizer makes, for the same frame and state, exactly what the training export wrote.

The bundled example episode goes through the real pipeline (the session's `one_episode_dataset`,
4096-point clouds); the live canonicalizer, built from the dataset's own provenance, is then given
each frame's raw RGB-D, the CER pose and width the dataset holds, the frame's embodiment mask and
the episode's background, and must reproduce every observation feature: the packed cloud and its
labels, CER pose and width, state bit for bit, and the canonical RGB view bit for bit against the
view the export encoded (and close to the decoded video frame, which is lossy).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import ONE_EPISODE_NUM_POINTS
from ved_data import api, artifacts
from ved_data.capture import CaptureMeta, read_color, read_depth_raw
from ved_data.deploy import LiveCanonicalizer
from ved_data.stages.base import RunOptions
from ved_data.stages.canonical import episode_view_background


@pytest.fixture(scope="module")
def exported(one_episode_dataset, request):
    root, repo_id = one_episode_dataset
    cache = Path(request.config.cache.mkdir("ved_data_one_episode"))
    result = api.canonicalize(cache / "ws", RunOptions(), [f"export.num_points={ONE_EPISODE_NUM_POINTS}"])
    episode = next(e for e in result.report.episodes if e.artifact("canonical"))
    stages = {stage: episode.artifact(stage)[0] for stage in ("ingest", "masks", "actions", "canonical")}
    return Path(root), repo_id, stages


def test_live_observation_equals_the_training_export(exported) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, repo_id, stages = exported
    meta = CaptureMeta.model_validate_json((stages["ingest"] / artifacts.CAPTURE_COPY).read_text())
    intrinsics = meta.camera.intrinsics()
    frames = artifacts.load_table(stages["ingest"] / artifacts.FRAMES_TABLE)
    actions = artifacts.load_table(stages["actions"] / artifacts.ACTIONS_TABLE)
    kept = np.flatnonzero(actions["kept"])

    def load(row: int):
        index = int(frames["frame_index"][row])
        color = read_color(Path(frames["color_path"][row]), index)
        depth = read_depth_raw(Path(frames["depth_path"][row]), index).astype(np.float32) * np.float32(meta.depth_scale)
        return color, depth

    background, seen, _, _ = episode_view_background(stages["masks"], frames["frame_index"], kept, load, intrinsics.shape, False)
    live = LiveCanonicalizer.from_dataset(root, intrinsics, "mask_cer", background=background, seen=seen)
    dataset = LeRobotDataset(repo_id, root=root)
    columns = dataset.hf_dataset.with_format("numpy")[:]
    views = artifacts.ViewSequence(stages["canonical"] / artifacts.VIEWS_FILE)
    masks = list(artifacts.iter_masks(stages["masks"] / artifacts.MASKS_FILE))
    image_key = "observation.images.cam"
    checked = 0
    for item in np.linspace(0, len(columns["index"]) - 1, 3).round().astype(int):
        row = int(np.flatnonzero(frames["frame_index"] == columns["frame_index"][item])[0])
        color, depth = load(row)
        out = live(color, depth, tcp_pose=actions["pose"][row], width=float(actions["width"][row]),
                   mask=masks[row], seed=int(columns["index"][item]))
        assert set(out) <= set(dataset.meta.features), set(out) - set(dataset.meta.features)
        for key, value in out.items():
            if key == image_key:
                continue
            stored = np.asarray(columns[key][item]).reshape(np.shape(value))
            np.testing.assert_array_equal(value, stored.astype(value.dtype), err_msg=key)
        cloud_index = int(np.flatnonzero(kept == row)[0])
        np.testing.assert_array_equal(out[image_key], views[cloud_index])
        decoded = (dataset[int(item)][image_key].numpy().transpose(1, 2, 0) * 255).round()
        assert np.abs(decoded - out[image_key].astype(np.float64)).mean() < 4.0  # video coding loss only
        checked += 1
    assert checked == 3
    assert {"point_cloud", "point_cloud_label", "cer.pose", "cer.width", "observation.state", image_key} <= set(out)


def test_cer_only_keeps_the_embodiment_and_adds_the_cer(exported) -> None:
    root, _, stages = exported
    meta = CaptureMeta.model_validate_json((stages["ingest"] / artifacts.CAPTURE_COPY).read_text())
    frames = artifacts.load_table(stages["ingest"] / artifacts.FRAMES_TABLE)
    actions = artifacts.load_table(stages["actions"] / artifacts.ACTIONS_TABLE)
    row = int(np.flatnonzero(actions["kept"])[0])
    color = read_color(Path(frames["color_path"][row]), int(frames["frame_index"][row]))
    depth = read_depth_raw(Path(frames["depth_path"][row]), int(frames["frame_index"][row])).astype(np.float32) * np.float32(meta.depth_scale)
    args = dict(tcp_pose=actions["pose"][row], width=float(actions["width"][row]))
    mask = list(artifacts.iter_masks(stages["masks"] / artifacts.MASKS_FILE))[row]
    cer_only = LiveCanonicalizer.from_dataset(root, meta.camera.intrinsics(), "cer_only")(color, depth, **args)
    mask_cer = LiveCanonicalizer.from_dataset(root, meta.camera.intrinsics(), "mask_cer")(color, depth, mask=mask, **args)
    assert (cer_only["point_cloud_label"] == 2).sum() == (mask_cer["point_cloud_label"] == 2).sum() > 0
    assert (cer_only["point_cloud_label"] > 0).sum() >= (mask_cer["point_cloud_label"] > 0).sum()
    with pytest.raises(Exception, match="mask"):
        LiveCanonicalizer.from_dataset(root, meta.camera.intrinsics(), "mask_cer")(color, depth, **args)
