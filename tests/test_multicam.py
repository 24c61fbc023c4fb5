"""Several cameras in one capture, on a genuinely two-camera episode: the renderer's scene seen from
the reference camera and from a second one 40° round it (ved_data.synth.multiview), with the second
camera's clock 13 ms behind and its last frames too late to pair; run through the real pipeline
(MediaPipe on the reference view, the depth-region masks, the fused canonical cloud, the export).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from conftest import write_raw_episode
from ved_data import api, artifacts
from ved_data.bench.synthetic import run_stages
from ved_data.capture import CaptureMeta, open_episode, read_color, read_depth_raw
from ved_data.errors import CaptureError
from ved_data.geometry.camera import deproject_depth, project_points
from ved_data.geometry.pointcloud import canonical_scene_cloud
from ved_data.geometry.voxel import WorkspaceBox
from ved_data.multicam.fusion import CameraView, fused_scene_cloud
from ved_data.multicam.geometry import transform_points
from ved_data.multicam.pairing import PairingConfig, nearest_frames
from ved_data.recipe import load_recipe
from ved_data.stages.base import RunOptions
from ved_data.synth import load_masks, load_pixel_truth
from ved_data.synth.multiview import CLOCK_OFFSET_S, SECOND_CAMERA, write_two_camera_episode

EPISODE = "two_000"
#: Reference frames whose second-camera partner is moved out of the tolerance (its stamps pushed late).
UNPAIRED = (10, 11)
LATE_S = 0.3
RECIPE = load_recipe("pour_balls")
WORKSPACE = WorkspaceBox(tuple(RECIPE.workspace.min), tuple(RECIPE.workspace.max))
VOXEL = RECIPE.cloud.voxel_size
VOXEL_DIAGONAL = VOXEL * np.sqrt(3)  # a voxel's mean lies within this of every point in that voxel


def _push_late(folder: Path, rows: tuple[int, ...], late_s: float) -> None:
    """Move the second camera's stamps of `rows` (and after) late, so those reference frames find no partner."""
    meta = json.loads((folder / "capture.json").read_text())
    stamps = meta["cameras"][0]["timestamps"]
    for row in range(min(rows), len(stamps)):
        stamps[row] += late_s
    (folder / "capture.json").write_text(json.dumps(meta, indent=2))


@pytest.fixture(scope="module")
def two_camera(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("multicam")
    folder = write_two_camera_episode(root / "raw" / EPISODE)
    _push_late(folder, UNPAIRED, LATE_S)
    workspace = root / "ws"
    ingest = api.ingest(root / "raw", "pour_balls", workspace, jobs=1)
    [episode] = ingest.episodes
    assert episode.failed is None, episode.failed
    result = api.canonicalize(workspace, RunOptions(), jobs=1)
    [canonical] = (workspace / "episodes" / EPISODE / "canonical").iterdir()
    raw = open_episode(folder)
    return {
        "folder": folder, "raw": raw, "camera": raw.extra_cameras[0], "report": episode, "result": result,
        "ingest": episode.artifact("ingest")[0], "masks": episode.artifact("masks")[0], "canonical": canonical,
        "T": np.asarray(raw.meta.cameras[0].T_ref_camera),
    }


def _outcome(report, stage: str):
    return next(o for o in report.outcomes if o.stage == stage)


def _frames(run: dict):
    """Per kept frame: (frame, fused scene points, ref colour/depth/mask, side colour/depth/mask) of paired frames."""
    clouds = artifacts.CloudSequence(run["canonical"] / artifacts.CLOUDS_FILE)
    ref_masks = artifacts.load_masks(run["masks"] / artifacts.MASKS_FILE)
    side_masks = artifacts.load_masks(run["masks"] / f"masks_{SECOND_CAMERA}.bin")
    camera = run["camera"]
    for k in range(len(clouds)):
        frame = int(clouds.frame_index[k])
        if frame in UNPAIRED:
            continue
        points, labels = clouds[k]
        side_depth = read_depth_raw(camera.depth_paths[frame]).astype(np.float32) * np.float32(camera.meta.depth_scale)
        yield (frame, points[labels == 1, :3].astype(np.float64),
               read_color(run["raw"].color_paths[frame]), run["raw"].read_depth_m(frame), ref_masks[frame],
               read_color(camera.color_paths[frame]), side_depth, side_masks[frame])


def test_nearest_timestamp_pairing_within_the_tolerance() -> None:
    reference = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    camera = np.array([0.012, 0.09, 0.26, 0.52])
    index, dt = nearest_frames(reference, camera, PairingConfig().tolerance_s(10.0))
    assert index.tolist() == [0, 1, -1, 2, -1]  # 0.2 is 60 ms from 0.26: beyond half a frame; 0.4 likewise
    np.testing.assert_allclose(dt[[0, 1, 3]], [0.012, -0.01, -0.04])


def test_ingest_pairs_the_second_camera_by_nearest_timestamp_and_counts_the_unpaired(two_camera) -> None:
    table = artifacts.load_table(two_camera["ingest"] / f"camera_{SECOND_CAMERA}.parquet")
    frames = two_camera["raw"].num_frames
    paired = [row for row in range(frames) if row not in UNPAIRED]
    assert table["camera_frame"][paired].tolist() == paired  # same instants, 13 ms apart on the clocks
    np.testing.assert_allclose(table["dt_s"][paired], CLOCK_OFFSET_S, atol=1e-6)
    assert (table["camera_frame"][list(UNPAIRED)] == -1).all() and (table["color_path"][list(UNPAIRED)] == "").all()
    assert _outcome(two_camera["report"], "ingest").counters[f"camera_{SECOND_CAMERA}_unpaired"] == len(UNPAIRED)
    # The kept reference frame without a partner is canonicalized from the reference camera alone, and counted.
    canonical_counts = json.loads((two_camera["canonical"] / "manifest.json").read_text())["counters"]
    kept_unpaired = [f for f in UNPAIRED if f in artifacts.CloudSequence(two_camera["canonical"] / artifacts.CLOUDS_FILE).frame_index]
    assert canonical_counts.get(f"frames_without_camera_{SECOND_CAMERA}", 0) == len(kept_unpaired) >= 1


def test_points_only_the_second_camera_sees_are_in_the_fused_cloud_in_place(two_camera) -> None:
    """Second-view scene points out of the reference's view or hidden from it (its depth there is nearer)
    appear in the fused cloud within a voxel, and are absent from the reference camera's own cloud."""
    truth = load_masks(two_camera["folder"] / "cameras" / SECOND_CAMERA)
    ref = two_camera["raw"].intrinsics
    side = two_camera["camera"].meta.camera.intrinsics()
    checked = 0
    for frame, fused, color, depth, ref_mask, _, side_depth, side_mask in _frames(two_camera):
        keep = (side_depth > 0) & ~side_mask & ~truth[frame]
        points = transform_points(two_camera["T"], deproject_depth(side_depth, side)[keep])
        points = points[WORKSPACE.contains(points)]
        uv, z = project_points(points, ref)
        u, v = np.round(uv[:, 0]), np.round(uv[:, 1])
        inside = np.isfinite(u) & (u >= 0) & (u < ref.width) & (v >= 0) & (v < ref.height)
        hidden = np.zeros(len(points), dtype=bool)
        seen_depth = depth[v[inside].astype(int), u[inside].astype(int)]
        hidden[np.flatnonzero(inside)] = (seen_depth > 0) & (seen_depth < z[inside] - 4 * VOXEL)
        only_side = points[~inside | hidden]
        assert len(only_side) > 5000, f"frame {frame}: the second view should add surfaces the reference misses"
        distance, _ = cKDTree(fused).query(only_side)
        assert distance.max() <= VOXEL_DIAGONAL, f"frame {frame}: a second-camera point is {distance.max():.4f} m off"
        reference_only, _ = canonical_scene_cloud(color, depth, ref, ref_mask, WORKSPACE, VOXEL)
        far, _ = cKDTree(reference_only).query(only_side)
        assert (far > 2 * VOXEL).mean() > 0.8  # measured 0.88-0.91: they come from the second camera
        checked += 1
    assert checked >= 8


def test_the_fused_cloud_agrees_with_each_cameras_own_cloud(two_camera) -> None:
    """Chamfer both ways between the fused cloud and the union of the cameras' own clouds stays within a
    voxel, and where both cameras see the objects their own clouds coincide (the extrinsics' direction
    matters: with T inverted no object point of one lands near the other's)."""
    ref = two_camera["raw"].intrinsics
    side = two_camera["camera"].meta.camera.intrinsics()
    T = two_camera["T"]
    T_world_ref = np.load(two_camera["folder"] / "ground_truth" / "ground_truth.npz")["T_world_cam"].astype(np.float64)
    near = {"right": [], "inverted": []}
    for frame, fused, color, depth, ref_mask, side_color, side_depth, side_mask in _frames(two_camera):
        own_ref, _ = fused_scene_cloud([CameraView(color, depth, ref, ref_mask, np.eye(4))], WORKSPACE, VOXEL)
        own_side, _ = fused_scene_cloud([CameraView(side_color, side_depth, side, side_mask, T)], WORKSPACE, VOXEL)
        union = np.concatenate([own_ref, own_side]).astype(np.float64)
        assert cKDTree(union).query(fused)[0].max() <= VOXEL_DIAGONAL
        assert cKDTree(fused).query(union)[0].max() <= VOXEL_DIAGONAL
        above_table = lambda cloud: cloud[transform_points(T_world_ref, cloud.astype(np.float64))[:, 2] > 2 * VOXEL]
        ref_tree = cKDTree(above_table(own_ref))
        for name, transform in (("right", T), ("inverted", np.linalg.inv(T))):
            moved, _ = fused_scene_cloud([CameraView(side_color, side_depth, side, side_mask, transform)], WORKSPACE, VOXEL)
            near[name].append(ref_tree.query(above_table(moved))[0] < 2 * VOXEL)
    right, inverted = np.concatenate(near["right"]).mean(), np.concatenate(near["inverted"]).mean()
    assert right > 0.4 and inverted < 0.02, (right, inverted)  # measured 0.53 and 0.00


def test_no_hand_or_arm_region_of_the_second_view_survives(two_camera) -> None:
    """The second camera's mask covers its ground-truth hand and arm: what it leaves are outline pixels
    (within a few px of the mask), under 1 % of the hand's pixels in all, and the held object stays."""
    folder = two_camera["folder"] / "cameras" / SECOND_CAMERA
    truth, held = load_masks(folder), load_pixel_truth(folder)["object_mask"]
    side = two_camera["camera"].meta.camera.intrinsics()
    hand_px = missed_px = object_px = object_masked = 0
    for frame, _, _, _, _, _, side_depth, side_mask in _frames(two_camera):
        points = transform_points(two_camera["T"], deproject_depth(side_depth, side).reshape(-1, 3))
        in_cloud = WORKSPACE.contains(points).reshape(side_depth.shape) & (side_depth > 0)
        hand = truth[frame] & in_cloud
        missed = hand & ~side_mask
        outline = cv2.distanceTransform((~side_mask).astype(np.uint8), cv2.DIST_L2, 3)
        assert missed.sum() <= 0.03 * hand.sum(), f"frame {frame}: {missed.sum()} of {hand.sum()} hand px unmasked"
        assert not missed.any() or outline[missed].max() <= 5, f"frame {frame}: a hand region survives"
        hand_px, missed_px = hand_px + hand.sum(), missed_px + missed.sum()
        object_px, object_masked = object_px + held[frame].sum(), object_masked + (held[frame] & side_mask).sum()
    assert missed_px < 0.01 * hand_px  # measured 0.66 %
    assert object_masked < 0.15 * object_px  # measured 4.0 %


def test_the_export_names_the_reference_camera_and_the_extrinsics(two_camera) -> None:
    provenance = json.loads((two_camera["result"].dataset_path / "meta" / "ved_data.json").read_text())
    cameras = provenance["cameras"]
    assert cameras["reference_camera"] == "front"
    entry = cameras["episodes"][EPISODE]
    assert entry["fused_cameras"] == ["front", SECOND_CAMERA]
    np.testing.assert_allclose(entry["T_ref_camera"][SECOND_CAMERA], two_camera["T"])


def test_the_reference_camera_alone_gives_the_one_camera_cloud() -> None:
    """The fused path with one view (identity extrinsics) makes the voxels of the fast frame path."""
    episode = open_episode(Path(__file__).resolve().parents[1] / "examples" / "raw" / "episode_000")
    color, depth = episode.read_color(5), episode.read_depth_m(5)
    mask = np.zeros(depth.shape, dtype=bool)
    mask[200:300, 250:400] = True
    fast_xyz, fast_rgb = canonical_scene_cloud(color, depth, episode.intrinsics, mask, WORKSPACE, VOXEL)
    xyz, rgb = fused_scene_cloud([CameraView(color, depth, episode.intrinsics, mask, np.eye(4))], WORKSPACE, VOXEL)
    assert xyz.shape == fast_xyz.shape
    np.testing.assert_allclose(xyz, fast_xyz, atol=1e-6)
    np.testing.assert_allclose(rgb, fast_rgb, atol=1e-6)


# --- the capture contract's errors (small episodes, no rendering) ------------------------------------


def _with_camera(folder: Path, name: str = "wrist", offset_s: float = 0.01, frames: int = 3, **overrides) -> Path:
    """Add an extra camera (random texture, like the reference) to a `write_raw_episode` folder."""
    write_raw_episode(folder / "cameras" / name, n_frames=frames, seed=1)
    (folder / "cameras" / name / "capture.json").unlink()
    meta = json.loads((folder / "capture.json").read_text())
    entry = {"name": name, "camera": meta["camera"], "depth_scale": 0.001, "T_ref_camera": np.eye(4).tolist(),
             "timestamps": [i / meta["fps"] + offset_s for i in range(frames)]} | overrides
    meta["cameras"] = [{k: v for k, v in entry.items() if v is not None}]
    (folder / "capture.json").write_text(json.dumps(meta))
    return folder


def test_a_one_camera_capture_stores_exactly_what_it_did(tmp_path: Path) -> None:
    meta = open_episode(write_raw_episode(tmp_path / "one")).meta
    stored = json.loads(meta.model_dump_json())
    assert "cameras" not in stored and "camera_name" not in stored  # the stored copy's bytes, and every key after it


def test_mismatched_cameras_are_one_clear_error(tmp_path: Path) -> None:
    listed_but_missing = _with_camera(write_raw_episode(tmp_path / "a"))
    import shutil

    shutil.rmtree(listed_but_missing / "cameras" / "wrist")
    (listed_but_missing / "cameras" / "other").mkdir(parents=True)
    with pytest.raises(CaptureError, match=r"mismatched cameras: capture.json lists 1 extra camera\(s\) \(wrist\) but "
                                           r"cameras/ holds 1 \(other\)") as error:
        open_episode(listed_but_missing)
    assert "a/capture.json" in str(error.value)
    not_listed = write_raw_episode(tmp_path / "b")
    write_raw_episode(not_listed / "cameras" / "wrist")
    with pytest.raises(CaptureError, match=r"lists 0 extra camera\(s\) \(none\) but cameras/ holds 1 \(wrist\)"):
        open_episode(not_listed)


def test_missing_or_bad_extrinsics_are_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(CaptureError, match=r"cameras.0.T_ref_camera: Field required"):
        open_episode(_with_camera(write_raw_episode(tmp_path / "a"), T_ref_camera=None))
    sheared = np.eye(4)
    sheared[0, 1] = 0.5
    with pytest.raises(CaptureError, match=r"T_ref_camera's rotation block is not a proper rotation"):
        open_episode(_with_camera(write_raw_episode(tmp_path / "b"), T_ref_camera=sheared.tolist()))


def test_a_camera_with_no_frame_within_the_tolerance_fails_its_episode_alone(tmp_path: Path) -> None:
    bad = _with_camera(write_raw_episode(tmp_path / "raw" / "bad"), offset_s=10.0)
    good = _with_camera(write_raw_episode(tmp_path / "raw" / "good"))
    report = run_stages([bad, good], tmp_path / "ws", ["ingest"])
    by_name = {e.episode: e for e in report.episodes}
    reason = by_name["bad"].failed.reason
    assert "camera wrist: no frame within 50.0 ms of any reference frame (its timestamps span 10.000-10.200 s" in reason
    assert "cameras/wrist" in reason
    assert by_name["good"].failed is None
    counters = _outcome(by_name["good"], "ingest").counters
    assert counters["camera_wrist_unpaired"] == 0 and counters["extra_cameras"] == 1


def test_converting_the_projects_own_layout_keeps_its_extra_cameras(tmp_path: Path) -> None:
    from ved_data.readers.convert import convert_input

    folder = write_two_camera_episode(tmp_path / "raw" / EPISODE)
    report = convert_input(tmp_path / "raw", tmp_path / "copy", fmt="folder")
    source, copy = open_episode(folder), open_episode(report.folders[0])
    assert copy.meta.camera_name == "front" and [c.name for c in copy.extra_cameras] == [SECOND_CAMERA]
    assert copy.meta.cameras[0].T_ref_camera == source.meta.cameras[0].T_ref_camera
    np.testing.assert_allclose(copy.extra_cameras[0].timestamps, source.extra_cameras[0].timestamps)
    np.testing.assert_array_equal(read_depth_raw(copy.extra_cameras[0].depth_paths[4]),
                                  read_depth_raw(source.extra_cameras[0].depth_paths[4]))


# --- RISE: a multi-camera episode read as one episode ------------------------------------------------

FRONT, SIDE = "104122061850", "104122062011"  # sorted: FRONT is the default reference


class _StreamAsReader:
    """An extra camera's stream as a reader (the RISE writer writes one reader per camera)."""

    def __init__(self, stream, source: Path):
        self.stream, self.source, self.name = stream, source, stream.name

    def calibration(self):
        return self.stream.calibration

    def frames(self):
        return self.stream.frames()


def _rise_task(folder: Path, task: Path) -> np.ndarray:
    """Write the two-camera episode in the RISE layout, extrinsics as RISE keeps them (marker -> camera);
    returns T_ref_camera of the second camera."""
    from ved_data.readers.folder import FolderReader
    from ved_data.readers.rise import write_episode as write_rise

    reference = FolderReader(folder)
    [stream] = reference.extra_cameras()
    T = np.asarray(stream.T_ref_camera)
    E_front = np.eye(4)
    E_front[:3, :3] = cv2.Rodrigues(np.array([0.3, -1.1, 0.4]))[0]
    E_front[:3, 3] = [0.2, -0.4, 1.1]
    write_rise(reference, task, EPISODE, FRONT, extrinsics=E_front)
    write_rise(_StreamAsReader(stream, folder), task, EPISODE, SIDE, extrinsics=np.linalg.inv(T) @ E_front)
    return T


def test_a_rise_multi_camera_episode_converts_to_one_episode_with_its_extrinsics(tmp_path: Path) -> None:
    from ved_data.readers.base import CameraSelection
    from ved_data.readers.convert import convert_input

    folder = write_two_camera_episode(tmp_path / "two" / EPISODE)
    task = tmp_path / "task"
    T = _rise_task(folder, task)
    split = convert_input(task, tmp_path / "split")  # the default stays one episode per camera
    assert sorted(p.name for p in split.folders) == [f"{EPISODE}_cam_{FRONT}", f"{EPISODE}_cam_{SIDE}"]

    fused = convert_input(task, tmp_path / "fused", cameras=CameraSelection(fuse=True))
    assert not fused.failures
    [out] = fused.folders
    episode = open_episode(out)
    assert out.name == EPISODE and episode.meta.camera_name == FRONT
    [camera] = episode.extra_cameras
    assert camera.name == SIDE
    np.testing.assert_allclose(camera.meta.T_ref_camera, T, atol=1e-9)
    np.testing.assert_allclose(camera.timestamps - episode.timestamps, CLOCK_OFFSET_S, atol=1e-6)  # one clock
    source = folder / "cameras" / SECOND_CAMERA
    for index in (0, 7):
        np.testing.assert_array_equal(read_color(camera.color_paths[index]), read_color(source / "color" / f"{index:06d}.png"))
        np.testing.assert_array_equal(read_depth_raw(camera.depth_paths[index]), read_depth_raw(source / "depth" / f"{index:06d}.png"))
    report = run_stages([out], tmp_path / "ws", ["ingest"])
    assert _outcome(report.episodes[0], "ingest").counters[f"camera_{SIDE}_unpaired"] == 0

    # `ingest --fuse-cameras` converts it into the workspace and runs the stages with both cameras.
    assert api.count_episodes(task, None, CameraSelection(fuse=True)) == 1
    ingested = api.ingest(task, "pour_balls", tmp_path / "ws-rise", jobs=1, cameras=CameraSelection(fuse=True))
    [fused_episode] = ingested.episodes
    assert fused_episode.episode == EPISODE and fused_episode.failed is None
    assert (fused_episode.artifact("masks")[0] / f"masks_{SIDE}.bin").is_file()

    other = convert_input(task, tmp_path / "other", cameras=CameraSelection(fuse=True, reference=SIDE))
    flipped = open_episode(other.folders[0])
    assert flipped.meta.camera_name == SIDE and flipped.extra_cameras[0].name == FRONT
    np.testing.assert_allclose(flipped.extra_cameras[0].meta.T_ref_camera, np.linalg.inv(T), atol=1e-9)


def test_rise_fusion_from_the_cli_and_its_errors_naming_the_camera(tmp_path: Path) -> None:
    from ved_data.readers.base import CameraSelection
    from ved_data.readers.convert import convert_input

    folder = write_two_camera_episode(tmp_path / "two" / EPISODE)
    task = tmp_path / "task"
    _rise_task(folder, task)
    cli = subprocess.run([str(Path(sys.executable).with_name("ved-data")), "convert", str(task), str(tmp_path / "cli"),
                          "--reference-camera", SIDE], capture_output=True, text=True, timeout=300)
    assert cli.returncode == 0, cli.stderr
    assert open_episode(tmp_path / "cli" / EPISODE).meta.camera_name == SIDE  # --reference-camera implies fusing
    unknown = convert_input(task, tmp_path / "unknown", cameras=CameraSelection(fuse=True, reference="999"))
    [(name, reason)] = unknown.failures
    assert name == EPISODE and f"reference camera 999 is not a camera of this episode (it has {FRONT}, {SIDE})" in reason
    [calib] = (task / "calib").iterdir()
    table = np.load(calib / "extrinsics.npy", allow_pickle=True).item()
    np.save(calib / "extrinsics.npy", np.array({FRONT: table[FRONT]}, dtype=object), allow_pickle=True)
    missing = convert_input(task, tmp_path / "missing", cameras=CameraSelection(fuse=True))
    [(name, reason)] = missing.failures
    assert f"missing extrinsics: {calib / 'extrinsics.npy'} has no entry for camera(s) {SIDE}" in reason
    assert not missing.folders and not any((tmp_path / "missing").iterdir())
    with pytest.raises(CaptureError, match="ros2 recordings hold one camera each"):
        convert_input(task, tmp_path / "ros", fmt="ros2", cameras=CameraSelection(fuse=True))
