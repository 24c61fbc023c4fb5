"""Metric lifting on synthetic geometry with exact ground truth.

The scene is built here: a hand skeleton (21 joints, MediaPipe order) made of spheres swept
along its bones, posed in front of a tilted background plane, ray-cast into a depth image, then
spoiled the way real depth is (noise growing with z^2, random dropouts, flying pixels on the
silhouette). The hand's radii differ from the library's `HAND_JOINT_RADIUS_M` on purpose.
"""

from __future__ import annotations

import numpy as np
import pytest

from ved_data.perception.landmarks import FrameFlag
from ved_data.perception.lifting import (
    FINGERTIP_IDS,
    LiftConfig,
    backproject,
    fit_rigid,
    lift_landmarks,
    project,
    robust_rigid_fit,
    sample_landmark_depth,
    self_calibrate_hidden_tips,
    thumb_sample_on_other_finger,
)

K = (600.0, 600.0, 320.0, 240.0)
H, W = 480, 640
BONES = [(0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (5, 6), (6, 7), (7, 8), (0, 9), (9, 10), (10, 11),
         (11, 12), (0, 13), (13, 14), (14, 15), (15, 16), (0, 17), (17, 18), (18, 19), (19, 20),
         (5, 9), (9, 13), (13, 17), (1, 5)]
# True joint radii of the synthetic hand (m): 1-2 mm off the library's constants.
TRUE_RADIUS = np.array([0.022, 0.016, 0.012, 0.010, 0.008, 0.013, 0.010, 0.009, 0.008, 0.013, 0.010,
                        0.009, 0.008, 0.012, 0.010, 0.009, 0.008, 0.011, 0.009, 0.008, 0.007])


def hand_model_points() -> np.ndarray:
    """(21, 3) joints of a slightly curled right hand in a hand frame (m): y up the fingers."""
    pts = np.zeros((21, 3))
    pts[1:5] = [[0.025, 0.020, 0.0], [0.045, 0.040, -0.005], [0.060, 0.058, -0.012], [0.070, 0.075, -0.020]]
    bases = {5: 0.022, 9: 0.0, 13: -0.019, 17: -0.036}
    lengths = {5: (0.040, 0.025, 0.020), 9: (0.045, 0.028, 0.022), 13: (0.042, 0.026, 0.020), 17: (0.034, 0.020, 0.018)}
    for base, x in bases.items():
        y = 0.090 if base != 17 else 0.080
        pts[base] = [x, y, 0.0]
        direction = np.array([0.0, 1.0, 0.0])
        for k, seg in enumerate(lengths[base]):
            curl = np.deg2rad(15 * (k + 1))
            direction = np.array([0.0, np.cos(curl), -np.sin(curl)])
            pts[base + k + 1] = pts[base + k] + seg * direction
    return pts


def rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    return (np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]]) @ np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
            @ np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]))


def swept_spheres(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sphere centres (M, 3) and radii (M,) covering every bone (radius interpolated)."""
    s = np.linspace(0.0, 1.0, 12)[:, None]
    centres = [joints[a] * (1 - s) + joints[b] * s for a, b in BONES]
    radii = [TRUE_RADIUS[a] * (1 - s[:, 0]) + TRUE_RADIUS[b] * s[:, 0] for a, b in BONES]
    return np.concatenate(centres), np.concatenate(radii)


def render_depth(joints: np.ndarray, background_z: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """Exact depth (H, W) of the sphere-swept hand over a tilted plane, and the hand's pixel mask."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[2]) / K[0], (v - K[3]) / K[1], np.ones_like(u)], axis=-1).reshape(-1, 3)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    plane_z = background_z + 0.0004 * (v.reshape(-1) - H / 2)
    depth = plane_z.copy()
    centres, radii = swept_spheres(joints)
    box = project(joints, K)
    lo, hi = box.min(0) - 40, box.max(0) + 40
    roi = np.flatnonzero((u.reshape(-1) > lo[0]) & (u.reshape(-1) < hi[0]) & (v.reshape(-1) > lo[1]) & (v.reshape(-1) < hi[1]))
    d = rays[roi]
    b = d @ centres.T
    disc = b ** 2 - np.sum(centres ** 2, axis=1)[None] + radii[None] ** 2
    t = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0)), np.inf).min(axis=1)
    hit = np.isfinite(t)
    z = t * d[:, 2]
    depth[roi[hit]] = np.minimum(depth[roi[hit]], z[hit])
    hand = np.zeros(H * W, dtype=bool)
    hand[roi[hit]] = z[hit] < plane_z[roi[hit]]
    return depth.reshape(H, W), hand.reshape(H, W)


def spoil(depth: np.ndarray, rng: np.random.Generator, dropout: float = 0.03) -> np.ndarray:
    """Real-sensor defects: z^2 noise, random holes and flying pixels on depth edges."""
    out = depth + rng.normal(0, 1.0, depth.shape) * 0.0015 * (depth / 0.5) ** 2
    gx = np.abs(np.diff(depth, axis=1, append=depth[:, -1:]))
    gy = np.abs(np.diff(depth, axis=0, append=depth[-1:, :]))
    edge = (np.maximum(gx, gy) > 0.05) & (rng.random(depth.shape) < 0.7)
    out[edge] = depth[edge] + rng.random(edge.sum()) * 0.3           # between hand and background
    out[rng.random(depth.shape) < dropout] = 0.0
    return out


def scene(seed: int = 0, angles=(0.3, -0.4, 2.8), position=(0.02, 0.03, 0.5)):
    """Ground-truth joints (21, 3) in the camera frame, MediaPipe-like world landmarks, pixels, depth."""
    rng = np.random.default_rng(seed)
    model = hand_model_points()
    joints = model @ rotation(*angles).T + np.asarray(position)
    world = model - model.mean(axis=0) + rng.normal(0, 0.002, model.shape)   # MediaPipe-like shape error
    pixels = project(joints, K) + rng.normal(0, 0.7, (21, 2))
    exact, hand = render_depth(joints)
    return joints, world, pixels, exact, hand, rng


def surface_truth(joints: np.ndarray) -> np.ndarray:
    """(21, 3) first hit of the camera ray through each joint centre with the hand (exact)."""
    rays = joints / np.linalg.norm(joints, axis=1, keepdims=True)
    centres, radii = swept_spheres(joints)
    b = rays @ centres.T
    disc = b ** 2 - np.sum(centres ** 2, axis=1)[None] + radii[None] ** 2
    t = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0)), np.inf).min(axis=1)
    return rays * t[:, None]


def test_backproject_then_project_is_identity():
    pixels = np.array([[0.0, 0.0], [320.0, 240.0], [639.5, 479.5]])
    points = backproject(pixels, np.array([0.4, 0.8, 2.0]), K)
    assert np.allclose(project(points, K), pixels)
    assert np.allclose(points[:, 2], [0.4, 0.8, 2.0])


def test_fit_rigid_recovers_pose_and_is_a_rotation():
    rng = np.random.default_rng(3)
    source = rng.normal(size=(21, 3))
    R = rotation(0.5, -1.0, 2.0)
    target = source @ R.T + [0.1, -0.2, 0.7]
    R_est, t_est = fit_rigid(source, target)
    assert np.allclose(R_est, R, atol=1e-9) and np.allclose(t_est, [0.1, -0.2, 0.7], atol=1e-9)
    assert np.isclose(np.linalg.det(R_est), 1.0)


def test_robust_fit_ignores_gross_outliers():
    rng = np.random.default_rng(4)
    source = rng.normal(scale=0.05, size=(21, 3))
    target = source @ rotation(0.2, 0.1, -0.3).T + [0.0, 0.0, 0.6]
    target[[2, 7, 11, 15, 19]] += rng.normal(scale=0.08, size=(5, 3))    # 5 of 21 badly wrong
    _, _, inliers, residual, scale = robust_rigid_fit(source, target)
    assert not inliers[[2, 7, 11, 15, 19]].any()
    assert inliers.sum() == 16 and residual < 1e-6 and scale == pytest.approx(1.0)


def test_window_sampling_rejects_holes_and_flying_pixels():
    depth = np.full((40, 40), 0.9)
    depth[:, :20] = 0.5                                   # near surface on the left half
    depth[:, 19:21] = np.linspace(0.55, 0.85, 40)[:, None]  # flying pixels on the edge
    depth[10:30:2, 10:19] = 0.0                           # holes
    depth[20, 18] = 0.2                                   # a lone near spike
    z, support = sample_landmark_depth(depth, np.array([[18.0, 20.0], [30.0, 20.0], [np.nan, np.nan]]))
    assert z[0] == pytest.approx(0.5) and support[0] >= 10
    assert z[1] == pytest.approx(0.9)
    assert np.isnan(z[2]) and support[2] == 0


def test_lifting_recovers_metric_landmarks_within_a_few_mm():
    joints, world, pixels, exact, _, rng = scene()
    result = lift_landmarks(pixels, world, spoil(exact, rng), K)
    assert result.flag == FrameFlag.OK and result.valid
    joint_error = np.linalg.norm(result.joints_cam - joints, axis=1)
    tips = list(FINGERTIP_IDS)
    tip_error = np.linalg.norm(result.landmarks_cam[tips] - surface_truth(joints)[tips], axis=1)
    assert np.median(joint_error) < 0.005 and joint_error.max() < 0.009, joint_error
    assert tip_error.max() < 0.006, tip_error
    grasp = 0.5 * (result.landmarks_cam[4] + result.landmarks_cam[8])
    grasp_truth = 0.5 * (surface_truth(joints)[4] + surface_truth(joints)[8])
    assert np.linalg.norm(grasp - grasp_truth) < 0.004
    assert result.residual_m < 0.006 and result.num_inliers >= 15


def test_flying_pixels_at_the_fingertips_fool_naive_sampling_but_not_the_lift():
    """Tips on a depth edge: a third of each 7x7 tip window (its centre included) holds values
    strewn between hand and background. Reading the centre pixel is off by centimetres."""
    joints, world, pixels, exact, _, rng = scene(seed=1)
    spoiled = spoil(exact, rng, dropout=0.0)
    tips = list(FINGERTIP_IDS)
    cols, rows = np.round(pixels[tips]).astype(int).T
    window = np.arange(-3, 4)
    rr = (rows[:, None, None] + window[None, :, None]).repeat(7, axis=2)
    cc = (cols[:, None, None] + window[None, None, :]).repeat(7, axis=1)
    strewn = rng.random(rr.shape) < 0.33
    strewn[:, 3, 3] = True
    spoiled[rr[strewn], cc[strewn]] = exact[rr[strewn], cc[strewn]] + 0.03 + 0.3 * rng.random(strewn.sum())
    truth = surface_truth(joints)[tips]
    naive_error = np.linalg.norm(backproject(pixels[tips], spoiled[rows, cols], K) - truth, axis=1)
    result = lift_landmarks(pixels, world, spoiled, K)
    tip_error = np.linalg.norm(result.landmarks_cam[tips] - truth, axis=1)
    assert naive_error.min() > 0.03
    assert result.valid and tip_error.max() < 0.006, tip_error


def test_holes_over_all_fingertips_are_completed_by_the_fit():
    joints, world, pixels, exact, _, rng = scene(seed=2, angles=(0.1, 0.5, 3.0), position=(-0.05, 0.0, 0.6))
    spoiled = spoil(exact, rng)
    for tip in FINGERTIP_IDS:                              # wipe a 15x15 hole at each fingertip
        c, r = np.round(pixels[tip]).astype(int)
        spoiled[r - 7:r + 8, c - 7:c + 8] = 0.0
    result = lift_landmarks(pixels, world, spoiled, K)
    tips = list(FINGERTIP_IDS)
    assert result.valid
    assert np.isnan(result.measured_cam[tips]).all()
    tip_error = np.linalg.norm(result.landmarks_cam[tips] - surface_truth(joints)[tips], axis=1)
    assert tip_error.max() < 0.008, tip_error


def test_occluding_object_in_front_of_fingertips_is_rejected():
    """An object 5 cm in front of the index finger: its depth must not pull the index tip."""
    joints, world, pixels, exact, _, rng = scene(seed=5)
    spoiled = spoil(exact, rng)
    c, r = np.round(pixels[8]).astype(int)
    spoiled[r - 12:r + 13, c - 12:c + 13] = joints[8, 2] - 0.05
    result = lift_landmarks(pixels, world, spoiled, K)
    assert result.valid and not result.inliers[8]
    assert np.linalg.norm(result.landmarks_cam[8] - surface_truth(joints)[8]) < 0.01


def test_all_holes_is_flagged_depth_missing():
    _, world, pixels, exact, _, _ = scene()
    result = lift_landmarks(pixels, world, np.zeros_like(exact), K)
    assert result.flag == FrameFlag.DEPTH_MISSING and not result.valid
    assert np.isnan(result.landmarks_cam).all()


def test_shape_that_does_not_fit_is_flagged_residual_high():
    joints, world, pixels, exact, _, rng = scene()
    scrambled = world[rng.permutation(21)]                 # a shape that is not this hand
    result = lift_landmarks(pixels, scrambled, spoil(exact, rng), K)
    assert result.flag & FrameFlag.FIT_RESIDUAL_HIGH and not result.valid


def test_missing_hand_is_flagged_no_hand():
    _, world, _, exact, _, _ = scene()
    result = lift_landmarks(np.full((21, 2), np.nan), world, exact, K)
    assert result.flag == FrameFlag.NO_HAND


def test_bad_inputs_raise_clear_errors():
    from ved_data.errors import VedError
    _, world, pixels, exact, _, _ = scene()
    with pytest.raises(VedError, match="intrinsics"):
        lift_landmarks(pixels, world, exact, (600.0, 600.0, 320.0))
    with pytest.raises(VedError, match=r"\(21, 2\)"):
        lift_landmarks(pixels[:5], world, exact, K)
    with pytest.raises(VedError, match="depth"):
        lift_landmarks(pixels, world, (exact * 1000).astype(np.uint16), K)


def test_world_landmarks_of_an_average_size_hand_are_rescaled():
    """MediaPipe's world landmarks follow an average hand; measured 0.73-0.80x on an adult one."""
    joints, world, pixels, exact, _, rng = scene(seed=6)
    small = world * 0.78
    spoiled = spoil(exact, rng)
    scaled = lift_landmarks(pixels, small, spoiled, K)
    rigid = lift_landmarks(pixels, small, spoiled, K, LiftConfig(estimate_scale=False))
    assert scaled.valid and scaled.scale == pytest.approx(1 / 0.78, rel=0.05)
    error_scaled = np.linalg.norm(scaled.joints_cam - joints, axis=1)
    error_rigid = np.linalg.norm(rigid.joints_cam - joints, axis=1)
    assert np.median(error_scaled) < 0.006 and np.median(error_rigid) > 1.5 * np.median(error_scaled)


def test_measured_fingertip_wins_over_a_wrong_model_thumb():
    """MediaPipe's 3D thumb is often centimetres off in depth; a measured thumb tip that keeps the
    thumb's bone length is kept, so the grasp point stays right."""
    joints, world, pixels, exact, _, rng = scene(seed=7)
    wrong = world.copy()
    wrong[3:5] += [0.0, 0.0, -0.05]                       # thumb IP and tip 5 cm off in depth
    result = lift_landmarks(pixels, wrong, spoil(exact, rng), K)
    assert result.valid and not result.inliers[4]
    assert np.linalg.norm(result.landmarks_cam[4] - surface_truth(joints)[4]) < 0.006


def test_seen_fingertip_wins_over_a_model_tip_far_behind_it():
    """MediaPipe's 3D index tip sometimes lies 25-40 mm *behind* a plainly visible tip of a finger
    pointing away from the camera: the sample then looks like an occluder in front of the
    model, but the depth runs on without a step from the seen DIP, so it is the finger, and it
    is kept."""
    angles = (-1.2, 0.5, 2.8)
    joints, world, pixels, exact, _, rng = scene(seed=8, angles=angles)
    assert joints[8, 2] > joints[7, 2] + 0.005             # the index points away from the camera
    wrong = world.copy()
    wrong[8] += rotation(*angles).T @ [0.0, 0.0, 0.04]     # index tip 4 cm too far from the camera
    result = lift_landmarks(pixels, wrong, spoil(exact, rng), K)
    assert result.valid and result.tip_measured[8]
    assert np.linalg.norm(result.landmarks_cam[8] - surface_truth(joints)[8]) < 0.006


def test_object_hiding_tip_and_distal_joint_is_still_an_occluder():
    """An object in front of the index DIP and tip: both samples lie on the object, with no depth
    step between them; the DIP's sample is itself in front of the model, so it is no anchor and
    the object is not taken for the fingertip."""
    joints, world, pixels, exact, _, rng = scene(seed=5)
    spoiled = spoil(exact, rng)
    lo = np.floor(np.minimum(pixels[7], pixels[8])).astype(int) - 10
    hi = np.ceil(np.maximum(pixels[7], pixels[8])).astype(int) + 10
    spoiled[lo[1]:hi[1], lo[0]:hi[0]] = min(joints[7, 2], joints[8, 2]) - 0.04
    result = lift_landmarks(pixels, world, spoiled, K)
    assert result.valid and not result.tip_measured[8]
    assert np.linalg.norm(result.landmarks_cam[8] - surface_truth(joints)[8]) < 0.012


def test_thumb_sample_on_another_finger_is_an_occluder_but_a_pinch_is_not():
    """Seen from the back of the hand, the thumb tip's pixel shows the index finger in front of it."""
    joints, *_ = scene()
    measured = joints.copy()
    measured[4] = joints[6] + [0.008, 0.0, -0.005]                  # on the index PIP's skin
    assert thumb_sample_on_other_finger(measured, LiftConfig())
    measured[4] = joints[8] + [0.008, 0.0, 0.0]                     # pinching the index tip
    assert not thumb_sample_on_other_finger(measured, LiftConfig())
    measured[4] = 0.5 * (joints[8] + joints[12])                    # tripod: index and middle tips
    assert not thumb_sample_on_other_finger(measured, LiftConfig())


def test_hidden_thumb_tip_takes_its_depth_from_the_frames_where_it_was_seen():
    """MediaPipe's thumb 4 cm too near the camera in every frame; the tip is seen in two frames and
    hidden (a depth hole) in two. Per frame the hidden tip would follow the wrong model; calibrated
    on the seen frames, it lands on the true tip."""
    angles = (0.3, -0.4, 2.8)
    config = LiftConfig()
    results, pixels_all, truths = [], [], []
    for frame in range(4):
        joints, world, pixels, exact, _, rng = scene(seed=7 + frame, angles=angles,
                                                     position=(0.02 + 0.005 * frame, 0.03, 0.5))
        wrong = world.copy()
        wrong[4] += rotation(*angles).T @ np.array([0.0, 0.0, -0.04])   # model tip 4 cm nearer
        depth = spoil(exact, rng)
        if frame >= 2:
            c, r = np.round(pixels[4]).astype(int)
            depth[r - 7:r + 8, c - 7:c + 8] = 0.0
        results.append(lift_landmarks(pixels, wrong, depth, K, config))
        pixels_all.append(pixels)
        truths.append(surface_truth(joints)[4])
    per_frame_error = [np.linalg.norm(results[t].landmarks_cam[4] - truths[t]) for t in (2, 3)]
    assert all(r.valid for r in results) and results[0].tip_measured[4] and not results[2].tip_measured[4]
    assert min(per_frame_error) > 0.025, per_frame_error
    moved = self_calibrate_hidden_tips(results, np.stack(pixels_all), K, config)
    assert moved >= 2
    calibrated_error = [np.linalg.norm(results[t].landmarks_cam[4] - truths[t]) for t in (2, 3)]
    assert max(calibrated_error) < 0.008, calibrated_error
    np.testing.assert_allclose(results[0].landmarks_cam[4], results[0].measured_cam[4])   # seen tips untouched
