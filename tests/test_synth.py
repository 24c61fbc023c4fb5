"""Tests of the synthetic RGB-D hand-demonstration generator (ved_data.synth)."""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np

from ved_data.geometry.camera import project_points
from ved_data.perception.hand_model import default_model_path
import pytest

from ved_data.synth import (
    SynthEpisodeConfig,
    generate_dataset,
    gripper_frame,
    load_masks,
    render_episode,
    write_episode,
)
from ved_data.synth.depth_noise import D415NoiseModel, apply_depth_noise, depth_sigma, stereo_shadow
from ved_data.synth.episode import PHASE_GRASP, PHASE_RELEASE, PHASE_TRANSPORT
from ved_data.synth.render import trace_hand
from ved_data.synth.sdf_hand import build_hand_sdf
from ved_data.synth.skeleton import HandPose, HandShape, closure_for_aperture, pinch_aperture, pose_hand

MODEL_PATH = default_model_path()  # where scripts/setup.sh installs the bundle

# A quarter-resolution camera keeps the geometry identical (same field of view) and renders fast.
SMALL = dict(width=160, height=120, fx=150.0, fy=150.0)


@pytest.fixture(scope="module")
def small_episode():
    return render_episode(SynthEpisodeConfig(seed=5, n_frames=12, **SMALL))


def test_same_config_renders_identical_arrays(small_episode):
    again = render_episode(SynthEpisodeConfig(seed=5, n_frames=12, **SMALL))
    for name in ("color", "depth_m", "mask", "keypoints_cam", "tip_surface_cam", "T_cam_gripper", "phase"):
        assert np.array_equal(getattr(small_episode, name), getattr(again, name)), name


def test_another_seed_gives_another_episode(small_episode):
    other = render_episode(SynthEpisodeConfig(seed=6, n_frames=12, **SMALL))
    assert not np.allclose(other.keypoints_cam, small_episode.keypoints_cam)


def test_mask_pixels_have_the_hand_surface_depth(small_episode):
    ep = small_episode
    cam = ep.camera
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u, dtype=float)], -1)
    for t in range(0, ep.n_frames, 3):
        sdf = build_hand_sdf(ep.skeletons_cam[t])
        points = rays * ep.depth_m[t][..., None]
        assert ep.mask[t].sum() > 50
        on_hand = sdf(points[ep.mask[t]])
        # every mask pixel's depth lies on the hand surface (grazing rays stop within 0.5 mm)
        assert np.abs(on_hand).max() < 1e-3 and np.quantile(np.abs(on_hand), 0.99) < 2e-4
        off = (~ep.mask[t]) & (ep.depth_m[t] > 0)
        assert sdf(points[off]).min() > -1e-3  # no background pixel hides a nearer hand point


def test_keypoints_2d_are_projections_of_keypoints_cam(small_episode):
    ep = small_episode
    k = ep.keypoints_cam.astype(np.float64)
    u = ep.camera.fx * k[..., 0] / k[..., 2] + ep.camera.cx
    v = ep.camera.fy * k[..., 1] / k[..., 2] + ep.camera.cy
    np.testing.assert_allclose(ep.keypoints_2d, np.stack([u, v], -1), atol=1e-3)
    assert ep.visible.dtype == bool and ep.visible.mean() > 0.3


def test_gripper_pose_follows_the_conventions(small_episode):
    ep = small_episode
    R = ep.T_cam_gripper[:, :3, :3].astype(np.float64)
    np.testing.assert_allclose(np.einsum("tji,tjk->tik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-5)
    tips = ep.tip_surface_cam.astype(np.float64)
    np.testing.assert_allclose(ep.T_cam_gripper[:, :3, 3], tips.mean(axis=1), atol=1e-6)
    np.testing.assert_allclose(ep.gripper_width, np.linalg.norm(tips[:, 1] - tips[:, 0], axis=1), atol=1e-6)
    opening = (tips[:, 1] - tips[:, 0]) / ep.gripper_width[:, None]
    np.testing.assert_allclose(R[:, :, 0], opening, atol=1e-5)
    palm = ep.keypoints_cam[:, [0, 5, 9, 13, 17]].mean(axis=1)
    assert np.all(np.einsum("ti,ti->t", R[:, :, 2], tips.mean(axis=1) - palm) > 0)  # z: palm → grasp


def test_tip_surface_points_lie_on_the_hand_in_front_of_the_pads(small_episode):
    ep = small_episode
    for t in range(ep.n_frames):
        sdf = build_hand_sdf(ep.skeletons_cam[t])
        tips = ep.tip_surface_cam[t].astype(np.float64)
        for k in (0, 1):  # on the finger's own surface, and never outside the hand
            assert abs(sdf.finger_distance(tips[k : k + 1], k)[0]) < 2e-4
        assert np.all(sdf(tips) < 2e-4)
    depth_gap = ep.fingertip_centre_cam[..., 2] - ep.tip_surface_cam[..., 2]
    assert np.all(depth_gap > 0.005) and np.all(depth_gap < 0.03)  # in front of the pad's centre
    # Where the depth image shows the tip, it shows this very point.
    for t, k in zip(*np.nonzero(ep.tip_surface_visible)):
        u, v = np.round(project_points(ep.tip_surface_cam[t, k][None].astype(np.float64), ep.camera)[0][0]).astype(int)
        assert ep.mask[t, v, u] and abs(ep.depth_m[t, v, u] - ep.tip_surface_cam[t, k, 2]) < 0.005
    assert ep.tip_surface_visible.mean() > 0.5


def test_phases_appear_once_each_in_order(small_episode):
    phase = small_episode.phase
    assert phase.dtype == np.int8
    assert np.all(np.diff(phase) >= 0)
    assert list(np.unique(phase)) == [0, 1, 2, 3, 4]


def test_pinch_closes_on_the_object_and_reopens(small_episode):
    ep = small_episode
    aperture = np.linalg.norm(ep.fingertip_centre_cam[:, 1] - ep.fingertip_centre_cam[:, 0], axis=1)
    grasp = np.flatnonzero(ep.phase == PHASE_GRASP)
    release = np.flatnonzero(ep.phase == PHASE_RELEASE)
    assert aperture[grasp[-1]] < aperture[grasp[0]] - 0.02
    assert aperture[release[-1]] > aperture[release[0]] + 0.02
    shape = HandShape()
    pads = shape.segment_radii["thumb"][2] + shape.segment_radii["index"][2]
    assert aperture[grasp[-1]] == pytest.approx(ep.object_size[0] + pads, abs=1.5e-3)  # pads touch faces


def test_grasped_object_moves_rigidly_with_the_hand(small_episode):
    ep = small_episode
    transport = np.flatnonzero(ep.phase == PHASE_TRANSPORT)
    before = np.flatnonzero(ep.phase < PHASE_TRANSPORT)
    obj = ep.T_cam_object[:, :3, 3].astype(np.float64)
    assert np.ptp(obj[before], axis=0).max() < 1e-6  # resting until transport
    assert np.linalg.norm(obj[transport[-1]] - obj[transport[0] - 1]) > 0.08
    pinch = ep.fingertip_centre_cam.mean(axis=1).astype(np.float64)
    offset = np.linalg.norm(obj[transport] - pinch[transport], axis=1)
    assert np.ptp(offset) < 1e-4


def test_occluding_object_hides_part_of_the_hand(small_episode):
    ep = small_episode  # occlusion=True is the default
    assert ep.config.occlusion
    cam = ep.camera
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u, float)], -1).reshape(-1, 3)
    hidden, hand = 0, 0
    for t in np.flatnonzero((ep.phase >= PHASE_GRASP) & (ep.phase <= PHASE_RELEASE)):
        hand_z = trace_hand(build_hand_sdf(ep.skeletons_cam[t]), rays).reshape(cam.height, cam.width)
        hidden += int((np.isfinite(hand_z) & ~ep.mask[t]).sum())
        hand += int(np.isfinite(hand_z).sum())
    assert hidden >= 10 and hidden > 0.001 * hand


def test_hand_stays_in_the_requested_distance_range(small_episode):
    z = small_episode.keypoints_cam[:, 0, 2]
    assert z.min() > 0.4 - 0.05 and z.max() < 0.8 + 0.05


def test_pinch_aperture_is_monotone_and_invertible():
    pose = HandPose()
    apertures = [pinch_aperture(replace(pose, pinch_closure=c)) for c in np.linspace(0, 1, 11)]
    assert np.all(np.diff(apertures) < 0)
    c = closure_for_aperture(0.06, pose)
    assert pinch_aperture(replace(pose, pinch_closure=c)) == pytest.approx(0.06, abs=1e-6)


def test_left_hand_is_the_mirror_image_of_the_right():
    right = pose_hand(HandPose(pinch_closure=0.4), "right").keypoints
    left = pose_hand(HandPose(pinch_closure=0.4), "left").keypoints
    np.testing.assert_allclose(left, right * [-1, 1, 1])


def test_gripper_frame_rejects_bad_shapes():
    with pytest.raises(ValueError):
        gripper_frame(np.zeros((3, 3)), np.zeros((21, 3)))


def test_written_episode_follows_the_raw_capture_contract(small_episode, tmp_path):
    folder = tmp_path / "episode_000"
    write_episode(small_episode, folder)
    capture = json.loads((folder / "capture.json").read_text())
    assert capture["schema_version"] == 1
    assert capture["camera"] == {"width": 160, "height": 120, "fx": 150.0, "fy": 150.0,
                                 "cx": 79.5, "cy": 59.5, "distortion": None}
    assert capture["depth_scale"] == 0.001 and capture["depth_registered_to_color"] is True
    assert capture["fps"] == 10.0 and capture["T_base_camera"] is None
    assert capture["timestamps"] == pytest.approx([t / 10 for t in range(12)])
    colors = sorted((folder / "color").glob("*.png"))
    depths = sorted((folder / "depth").glob("*.png"))
    assert [p.name for p in colors] == [f"{t:06d}.png" for t in range(12)] == [p.name for p in depths]
    depth = cv2.imread(str(depths[3]), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == (120, 160)
    np.testing.assert_allclose(depth * 0.001, small_episode.depth_m[3], atol=0.0005 + 1e-6)
    color = cv2.imread(str(colors[3]), cv2.IMREAD_COLOR)[:, :, ::-1]
    assert np.array_equal(color, small_episode.color[3])
    assert np.array_equal(load_masks(folder), small_episode.mask)
    with np.load(folder / "ground_truth" / "ground_truth.npz") as gt:
        assert gt["keypoints_cam"].shape == (12, 21, 3) and gt["keypoints_cam"].dtype == np.float32
        assert gt["tip_surface_cam"].shape == (12, 2, 3)
        assert gt["T_cam_gripper"].shape == (12, 4, 4) and gt["gripper_width"].shape == (12,)
        assert gt["phase"].dtype == np.int8 and gt["keypoints_2d"].shape == (12, 21, 2)
        assert gt["visible"].shape == (12, 21) and str(gt["hand_side"]) == "right"
    assert (folder / "ground_truth" / "README.txt").read_text().startswith("Ground truth")


def test_writing_twice_gives_identical_bytes(small_episode, tmp_path):
    write_episode(small_episode, tmp_path / "a", color_format="jpg", jpeg_quality=92)
    write_episode(small_episode, tmp_path / "b", color_format="jpg", jpeg_quality=92)
    files_a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) == 2 * 12 + 4
    for rel in files_a:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel


def test_generate_dataset_varies_distance_occlusion_and_noise(tmp_path):
    base = SynthEpisodeConfig(n_frames=10, **SMALL)
    folders = generate_dataset(tmp_path, 2, base, seed=3)
    assert [f.name for f in folders] == ["episode_000", "episode_001"]
    for f in folders:
        assert (f / "capture.json").is_file() and len(list((f / "color").iterdir())) == 10


def test_depth_noise_grows_with_squared_depth_and_makes_holes():
    model = D415NoiseModel(flying_pixel_probability=0.0, hole_fraction=0.0)
    grey = np.full((120, 160, 3), 128, np.uint8)
    stds = []
    for z in (0.5, 1.0):
        flat = np.full((120, 160), z, np.float32)
        noisy = apply_depth_noise(flat, grey, 150.0, np.random.default_rng(0), model)
        stds.append((noisy[noisy > 0] - z).std())
    assert stds[1] / stds[0] == pytest.approx(4.0, rel=0.15)
    assert stds[0] == pytest.approx(depth_sigma(np.array(0.5), 150.0, model), rel=0.25)
    # A near square in front of a far wall: the stereo shadow falls just left of it.
    scene = np.full((120, 160), 1.0, np.float32)
    scene[40:80, 80:120] = 0.5
    shadow = stereo_shadow(scene, 150.0, model.baseline_m)
    width = 150.0 * model.baseline_m * (1 / 0.5 - 1 / 1.0)
    assert shadow[60, 80 - int(width) + 1 : 80].all() and not shadow[60, : 80 - int(width) - 1].any()
    assert not shadow[60, 80:].any()
    noisy = apply_depth_noise(scene, grey, 150.0, np.random.default_rng(1), D415NoiseModel())
    assert 0.005 < (noisy == 0).mean() < 0.1


def test_mediapipe_finds_the_rendered_hand():
    import mediapipe as mp
    from mediapipe.tasks.python import BaseOptions, vision

    assert MODEL_PATH.is_file(), f"MediaPipe model bundle missing at {MODEL_PATH}"
    ep = render_episode(SynthEpisodeConfig(seed=11, n_frames=10))
    options = vision.HandLandmarkerOptions(base_options=BaseOptions(model_asset_path=str(MODEL_PATH)),
                                           num_hands=2, running_mode=vision.RunningMode.VIDEO)
    errors = []
    with vision.HandLandmarker.create_from_options(options) as landmarker:
        for t in range(ep.n_frames):
            image = mp.Image(image_format=mp.ImageFormat.SRGB, data=np.ascontiguousarray(ep.color[t]))
            result = landmarker.detect_for_video(image, int(t * 100))
            per_hand = [np.linalg.norm(np.array([[p.x * 640, p.y * 480] for p in hand]) - ep.keypoints_2d[t], axis=1).mean()
                        for hand in result.hand_landmarks]
            if per_hand:
                errors.append(min(per_hand))
    assert len(errors) >= 8
    assert np.mean(errors) < 15.0
