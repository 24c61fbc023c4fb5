"""Scripted pick-and-place episodes with exact ground truth.

Why scripted: benchmarks must know, per frame, where the joints, fingertips and gripper frame
truly are and which phase the demonstration is in. One episode is: approach (pinch open) →
grasp (wrist still, pinch closes on the object's faces) → transport (object carried rigidly
with the hand) → release (pinch opens) → retreat. Trajectories are minimum-jerk blends, so
velocities are smooth like a person's.

Geometry (world frame: table top z = 0, +z up): the grasped object stands upright; at grasp
the opening axis (thumb → index) is horizontal and the thumb/index pads touch the object's
two faces; the approach axis leans by a sampled tilt. Where the arm comes from decides what
hides what: with `occlusion=True` it reaches in from behind the object (as seen by the camera),
so the object hides part of the hand; otherwise from the side.

Ground truth follows docs/conventions.md; the tip points are *surface* points (see
`tip_surface_points`), because MediaPipe landmarks lifted with depth are surface points.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ved_data.synth import conditions as cond
from ved_data.synth import scene as scene_mod
from ved_data.synth.conditions import Conditions
from ved_data.synth.depth_noise import D415NoiseModel, apply_depth_noise, depth_sigma
from ved_data.geometry.camera import CameraIntrinsics, project_points, ray_grid
from ved_data.synth.render import Lighting, RenderStyle, Sleeve, render_frame, sphere_trace
from ved_data.synth.sdf_hand import FLATTEN, HandSDF, build_hand_sdf
from ved_data.synth.skeleton import (
    FINGER_KEYPOINTS,
    MM,
    PALM_CENTRE_KEYPOINTS,
    HandPose,
    HandShape,
    HandSkeleton,
    closure_for_aperture,
    fingertip_cap_centres,
    pose_hand,
    rotation_about_axis,
)

logger = logging.getLogger(__name__)

PHASE_APPROACH, PHASE_GRASP, PHASE_TRANSPORT, PHASE_RELEASE, PHASE_RETREAT = range(5)
PHASE_NAMES = ("approach", "grasp", "transport", "release", "retreat")

CONTACT_BELOW_TOP = 15 * MM
"""The fingertip pads touch the object this far below its top face."""
PREGRASP_EXTRA_APERTURE = 35 * MM
"""How much wider than the object the pinch opens before closing on it."""
RELAXED_CLOSURE = 0.35
VISIBILITY_TOLERANCE = 10 * MM
"""A keypoint counts as visible if nothing lies more than this in front of its own surface."""
VISIBILITY_SEARCH_PX = 2
TIP_VISIBLE_TOLERANCE = 5 * MM


@dataclass
class SynthEpisodeConfig:
    """Everything that decides one synthetic episode; equal configs render identical arrays."""

    seed: int = 0
    n_frames: int = 36
    fps: float = 10.0
    width: int = 640
    height: int = 480
    fx: float = 600.0
    fy: float = 600.0
    distance_range: tuple[float, float] = (0.4, 0.8)
    """Range (m) the hand's distance from the camera should stay in."""
    depth_noise: bool = False
    """Add RealSense-D415-like depth artefacts (see depth_noise.py)."""
    depth_noise_model: D415NoiseModel | None = None
    """Parameters of those artefacts; None = D415NoiseModel() defaults."""
    occlusion: bool = True
    """Arm reaches in from behind the grasped object so the object hides part of the hand."""
    hand_side: str = "right"
    object_kind: str | None = None
    """"box" or "cylinder" for the grasped object; None draws one from the seed."""
    object_width_range: tuple[float, float] = (0.032, 0.045)
    object_height_range: tuple[float, float] = (0.055, 0.075)
    transport_distance_range: tuple[float, float] = (0.12, 0.20)
    lift_height_range: tuple[float, float] = (0.05, 0.08)
    camera_elevation_deg_range: tuple[float, float] = (38.0, 55.0)
    approach_tilt_deg_range: tuple[float, float] = (-10.0, 25.0)
    n_distractors: int = 2
    phase_fractions: tuple[float, float, float, float, float] = (0.30, 0.14, 0.30, 0.12, 0.14)
    lighting: Lighting = field(default_factory=Lighting)
    conditions: Conditions = field(default_factory=Conditions)
    """Hard real-capture conditions to reproduce (synth/conditions.py); all off by default."""

    def __post_init__(self) -> None:
        if self.hand_side not in ("right", "left"):
            raise ValueError(f"hand_side must be 'right' or 'left', got {self.hand_side!r}")
        if self.n_frames < 10:
            raise ValueError(f"n_frames must be ≥ 10 to hold all five phases, got {self.n_frames}")
        if not 0 < self.distance_range[0] < self.distance_range[1]:
            raise ValueError(f"distance_range must be increasing and positive, got {self.distance_range}")

    @property
    def camera(self) -> CameraIntrinsics:
        return CameraIntrinsics(self.width, self.height, self.fx, self.fy,
                                (self.width - 1) / 2.0, (self.height - 1) / 2.0)


@dataclass
class SynthEpisode:
    """A rendered episode. T frames, H×W pixels, camera frame = OpenCV, metres.

    color (T, H, W, 3) uint8; depth_m (T, H, W) float32 (0 = no reading); mask (T, H, W) bool;
    keypoints_cam (T, 21, 3); keypoints_2d (T, 21, 2); visible (T, 21) bool;
    tip_surface_cam (T, 2, 3) thumb/index tip surface points; tip_surface_visible (T, 2) bool;
    fingertip_centre_cam (T, 2, 3) centres of the thumb/index end spheres;
    T_cam_gripper (T, 4, 4); gripper_width (T,); phase (T,) int8; T_cam_object (T, 4, 4) of the
    grasped object; timestamps (T,) s. `skeletons_cam` keeps the posed skeletons (not written).
    """

    config: SynthEpisodeConfig
    camera: CameraIntrinsics
    timestamps: np.ndarray
    color: np.ndarray
    depth_m: np.ndarray
    mask: np.ndarray
    keypoints_cam: np.ndarray
    keypoints_2d: np.ndarray
    visible: np.ndarray
    tip_surface_cam: np.ndarray
    tip_surface_visible: np.ndarray
    fingertip_centre_cam: np.ndarray
    T_cam_gripper: np.ndarray
    gripper_width: np.ndarray
    phase: np.ndarray
    T_cam_object: np.ndarray
    object_kind: str
    object_size: np.ndarray
    T_world_cam: np.ndarray
    hand_side: str
    object_mask: np.ndarray
    """(T, H, W) bool: pixels showing the grasped object (nothing in front of it)."""
    forearm_mask: np.ndarray
    """(T, H, W) bool: the forearm part of `mask` (FOREARM_PART_START_M or more up the arm)."""
    invalid_depth: np.ndarray
    """(T, H, W) bool: a surface is there but depth_m has no reading (holes, bands, shadows)."""
    flying_depth: np.ndarray
    """(T, H, W) bool: depth_m has a reading off the true surface (flying / mixed pixels)."""
    skeletons_cam: list[HandSkeleton] = field(repr=False, default_factory=list)

    @property
    def n_frames(self) -> int:
        return int(self.color.shape[0])


def gripper_frame(tips: np.ndarray, keypoints: np.ndarray) -> tuple[np.ndarray, float]:
    """T (4, 4) and width of the gripper frame of docs/conventions.md.

    tips: (2, 3) thumb-tip and index-tip points; keypoints: (21, 3) for the palm centre.
    origin = tip midpoint; x = thumb → index; z = palm-centre → origin made orthogonal to x;
    y = z × x.
    """
    if tips.shape != (2, 3) or keypoints.shape != (21, 3):
        raise ValueError(f"tips (2, 3) and keypoints (21, 3) expected, got {tips.shape}, {keypoints.shape}")
    origin = tips.mean(axis=0)
    palm_centre = keypoints[list(PALM_CENTRE_KEYPOINTS)].mean(axis=0)
    opening = tips[1] - tips[0]
    width = float(np.linalg.norm(opening))
    x = opening / width
    v = origin - palm_centre
    z = v - np.dot(v, x) * x
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = origin
    return T, width


def _kinematic_gripper(skeleton: HandSkeleton) -> np.ndarray:
    """Gripper frame T (4, 4) from the fingertip sphere centres: view-independent, for scripting."""
    return gripper_frame(fingertip_cap_centres(skeleton), skeleton.keypoints)[0]


def _minimum_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


def _rot_z(angle: float) -> np.ndarray:
    return rotation_about_axis(np.array([0.0, 0.0, 1.0]), angle)


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _interp_pose(T0: np.ndarray, T1: np.ndarray, s: float) -> np.ndarray:
    """Pose between T0 and T1 at fraction s (rotation by axis-angle, translation linear)."""
    dR = T0[:3, :3].T @ T1[:3, :3]
    angle = np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0))
    axis = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]])
    if angle < 1e-6 or np.linalg.norm(axis) < 1e-9:  # no rotation (poses never differ by ~π here)
        R = T0[:3, :3]
    else:
        R = T0[:3, :3] @ rotation_about_axis(axis, s * angle)
    return _pose(R, (1 - s) * T0[:3, 3] + s * T1[:3, 3])


def phase_boundaries(n_frames: int, fractions: tuple[float, ...]) -> np.ndarray:
    """(6,) first frame of each phase plus n_frames.

    Every phase gets 2 frames; the remaining n_frames − 10 are shared in proportion to
    `fractions` (largest remainder), so any n_frames ≥ 10 works.
    """
    if n_frames < 2 * len(fractions):
        raise ValueError(f"{n_frames} frames cannot hold {len(fractions)} phases of ≥ 2 frames")
    f = np.asarray(fractions, dtype=float)
    share = f / f.sum() * (n_frames - 2 * len(f))
    counts = 2 + np.floor(share).astype(int)
    order = np.argsort(-(share - np.floor(share)), kind="stable")
    counts[order[: n_frames - counts.sum()]] += 1
    return np.concatenate([[0], np.cumsum(counts)])


@dataclass
class _Script:
    """Per-frame wrist poses (world), pinch closures and grasped-object poses (world)."""

    T_world_hand: list[np.ndarray]
    closure: np.ndarray
    T_world_object: list[np.ndarray]
    phase: np.ndarray


def _sample_scene(config: SynthEpisodeConfig, rng: np.random.Generator):
    """Camera, grasped object (index 0) and distractors.

    Returns (scene, object start, object goal, horizontal view direction, horizontal image-right
    direction, sampled hand distance).
    """
    small = config.conditions.small_held_object
    kind = config.object_kind or ("box" if rng.random() < 0.6 else "cylinder")
    width = rng.uniform(*(cond.SMALL_OBJECT_WIDTH_RANGE if small else config.object_width_range))
    height = rng.uniform(*(cond.SMALL_OBJECT_HEIGHT_RANGE if small else config.object_height_range))
    if small:
        kind = "box"  # a foam block
    size = np.array([width, width if kind == "cylinder" else rng.uniform(0.03, 0.05), height])
    palette = rng.permutation(len(scene_mod.OBJECT_PALETTE))

    lo, hi = config.distance_range
    margin = min(0.1, (hi - lo) / 4)
    distance = rng.uniform(lo + margin, hi - margin)
    elevation = np.deg2rad(rng.uniform(*config.camera_elevation_deg_range))
    azimuth = np.deg2rad(rng.uniform(-15.0, 15.0))
    view_h = np.array([np.sin(azimuth), np.cos(azimuth), 0.0])
    right_h = np.array([np.cos(azimuth), -np.sin(azimuth), 0.0])
    start = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03), height / 2])
    move_angle = rng.uniform(-0.5, 0.5) + (0.0 if rng.random() < 0.5 else np.pi)
    move = (np.cos(move_angle) * right_h + np.sin(move_angle) * view_h) * rng.uniform(*config.transport_distance_range)
    start[:2] -= move[:2] / 2
    goal = start + move
    target = (start + goal) / 2 + np.array([0.0, 0.0, 0.06])
    cam_pos = target - distance * np.array([view_h[0] * np.cos(elevation), view_h[1] * np.cos(elevation), -np.sin(elevation)])
    T_world_cam = scene_mod.look_at(cam_pos, target)

    condition_rng = np.random.default_rng([config.seed, cond.CONDITION_STREAM])
    albedo = (cond.FOAM_PALETTE[condition_rng.integers(len(cond.FOAM_PALETTE))] if small
              else scene_mod.OBJECT_PALETTE[palette[0]])
    grasped = scene_mod.SceneObject(kind, size, albedo, _pose(_rot_z(rng.uniform(-0.3, 0.3)), start))
    objects = [grasped]
    for i in range(config.n_distractors):
        for _ in range(50):
            d_kind = "box" if rng.random() < 0.5 else "cylinder"
            d_size = np.array([rng.uniform(0.04, 0.09), rng.uniform(0.04, 0.09), rng.uniform(0.03, 0.10)])
            if d_kind == "cylinder":
                d_size[1] = d_size[0]
            pos = target[:2] + rng.uniform(-0.22, 0.22, 2) + 0.12 * view_h[:2]
            clear = min(np.linalg.norm(pos - start[:2]), np.linalg.norm(pos - goal[:2]),
                        *(np.linalg.norm(pos - o.T_world_object[:2, 3]) for o in objects))
            if clear > 0.11:
                break
        objects.append(scene_mod.SceneObject(
            d_kind, d_size, scene_mod.OBJECT_PALETTE[palette[1 + i % (len(palette) - 1)]],
            _pose(_rot_z(rng.uniform(0, np.pi)), np.array([pos[0], pos[1], d_size[2] / 2]))))
    scene = scene_mod.TabletopScene(
        T_world_cam, objects, scene_mod.smooth_noise_texture(rng), wood_angle=rng.uniform(0, np.pi),
        wall_normal_world=-view_h, wall_point_world=target + view_h * scene_mod.WALL_DISTANCE - [0, 0, target[2]],
        wall_albedo=cond.WHITE_WALL_ALBEDO if config.conditions.overexposed else scene_mod.WALL_ALBEDO)
    return scene, start, goal, view_h, right_h, distance


def _grasp_hand_pose(config, rng, base_pose: HandPose, closure: float, obj: scene_mod.SceneObject,
                     view_h: np.ndarray, right_h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World pose of the hand frame at grasp and of the object then.

    The opening axis is horizontal; the yaw is set so that the forearm points where the arm
    comes from, and the approach tilt so that the forearm rises from the wrist.
    """
    skeleton = pose_hand(replace(base_pose, pinch_closure=closure), config.hand_side)
    T_hand_gripper = _kinematic_gripper(skeleton)
    forearm_g = T_hand_gripper[:3, :3].T @ skeleton.forearm_dir
    side_sign = 1.0 if config.hand_side == "right" else -1.0
    arm_angle = np.deg2rad(rng.uniform(0.0, 40.0) if config.occlusion else rng.uniform(65.0, 105.0))
    arm_h = np.cos(arm_angle) * view_h + side_sign * np.sin(arm_angle) * right_h
    base = np.diag([1.0, -1.0, -1.0])  # x horizontal, z straight down
    tilts = np.deg2rad(np.linspace(*config.approach_tilt_deg_range, 15))
    ok = [t for t in tilts if 0.3 < (rotation_about_axis(np.array([1.0, 0, 0]), t) @ base @ forearm_g)[2] < 0.75]
    tilt = float(rng.choice(ok)) if ok else float(tilts[-1])
    R0 = rotation_about_axis(np.array([1.0, 0.0, 0.0]), tilt) @ base
    f0 = R0 @ forearm_g
    yaw = np.arctan2(arm_h[1], arm_h[0]) - np.arctan2(f0[1], f0[0])
    R_world_gripper = _rot_z(yaw) @ R0
    top = obj.T_world_object[2, 3] + obj.size[2] / 2
    grasp_point = np.array([obj.T_world_object[0, 3], obj.T_world_object[1, 3], top - CONTACT_BELOW_TOP])
    T_world_gripper = _pose(R_world_gripper, grasp_point)
    T_world_hand = T_world_gripper @ np.linalg.inv(T_hand_gripper)
    # Object upright, its x axis along the (horizontal) opening axis, centre under the grasp.
    x_obj = R_world_gripper[:, 0]
    R_obj = np.stack([x_obj, np.cross([0.0, 0.0, 1.0], x_obj), [0.0, 0.0, 1.0]], axis=1)
    T_world_object = _pose(R_obj, obj.T_world_object[:3, 3])
    return T_world_hand, T_world_object


def _script(config, rng, scene, start, goal, view_h, right_h) -> tuple[_Script, HandPose, scene_mod.TabletopScene]:
    """Wrist, pinch and object trajectories for all frames."""
    base_pose = HandPose(
        other_finger_curl=rng.uniform(0.3, 0.6),
        finger_spread=rng.uniform(-0.05, 0.12),
        wrist_extension=rng.uniform(0.15, 0.4),
        wrist_deviation=rng.uniform(-0.1, 0.1),
    )
    obj = scene.objects[0]
    finger_gap = HandShape().segment_radii["thumb"][2] + HandShape().segment_radii["index"][2]
    closed = closure_for_aperture(obj.size[0] + finger_gap, base_pose, config.hand_side)
    opened = closure_for_aperture(obj.size[0] + finger_gap + PREGRASP_EXTRA_APERTURE, base_pose, config.hand_side)
    T_grasp, T_obj_start = _grasp_hand_pose(config, rng, base_pose, closed, obj, view_h, right_h)
    scene = scene_mod.with_object_pose(scene, 0, T_obj_start)
    T_hand_object = np.linalg.inv(T_grasp) @ T_obj_start

    up = np.array([0.0, 0.0, 1.0])
    arm_dir = T_grasp[:3, :3] @ pose_hand(base_pose, config.hand_side).forearm_dir
    arm_h = arm_dir - arm_dir[2] * up
    arm_h /= np.linalg.norm(arm_h)
    yaw_change = rng.uniform(-0.35, 0.35)
    move = goal - start
    T_place = _pose(_rot_z(yaw_change) @ T_grasp[:3, :3], T_grasp[:3, 3] + move)
    T_place[:3, 3] = _rot_z(yaw_change) @ (T_grasp[:3, 3] - start) + goal  # rotate about the object
    begin_yaw = rng.uniform(-0.3, 0.3)  # the draws keep the order of the one-line original
    back, rise = rng.uniform(0.08, 0.14), rng.uniform(0.10, 0.15)
    if config.conditions.arm_from_border:  # start with the hand out of view, up the arm's way in
        entry_rng = np.random.default_rng([config.seed, cond.CONDITION_STREAM, 1])
        back = entry_rng.uniform(*cond.BORDER_ENTRY_DISTANCE_RANGE_M)
        rise = entry_rng.uniform(*cond.BORDER_ENTRY_RISE_RANGE_M)
    T_begin = _pose(_rot_z(begin_yaw) @ T_grasp[:3, :3], T_grasp[:3, 3] + arm_h * back + up * rise)
    T_pregrasp = _pose(T_grasp[:3, :3], T_grasp[:3, 3] + up * 0.05 + arm_h * 0.02)
    T_end = _pose(_rot_z(rng.uniform(-0.3, 0.3)) @ T_place[:3, :3],
                  T_place[:3, 3] + arm_h * rng.uniform(0.06, 0.12) + up * rng.uniform(0.10, 0.14))
    lift = rng.uniform(*config.lift_height_range)

    bounds = phase_boundaries(config.n_frames, config.phase_fractions)
    wrists, closures, objects, phases = [], [], [], []
    for t in range(config.n_frames):
        phase = int(np.searchsorted(bounds, t, side="right") - 1)
        first, last = bounds[phase], bounds[phase + 1] - 1
        s = (t - first) / max(last - first, 1)
        if phase == PHASE_APPROACH:
            s2 = _minimum_jerk(np.array(s * 1.0))
            if s2 < 0.7:
                T = _interp_pose(T_begin, T_pregrasp, float(_minimum_jerk(np.array(s2 / 0.7))))
            else:
                T = _interp_pose(T_pregrasp, T_grasp, float(_minimum_jerk(np.array((s2 - 0.7) / 0.3))))
            c = RELAXED_CLOSURE + (opened - RELAXED_CLOSURE) * float(_minimum_jerk(np.array(s / 0.6)))
        elif phase == PHASE_GRASP:
            T, c = T_grasp, opened + (closed - opened) * float(_minimum_jerk(np.array(s)))
        elif phase == PHASE_TRANSPORT:
            m = float(_minimum_jerk(np.array(s)))
            T = _interp_pose(T_grasp, T_place, m)
            T[:3, 3] += up * lift * np.sin(np.pi * m)
            c = closed
        elif phase == PHASE_RELEASE:
            T, c = T_place, closed + (opened - closed) * float(_minimum_jerk(np.array(s)))
        else:
            T = _interp_pose(T_place, T_end, float(_minimum_jerk(np.array(s))))
            c = opened + (RELAXED_CLOSURE - opened) * float(_minimum_jerk(np.array(s)))
        if phase == PHASE_TRANSPORT or (phase == PHASE_RELEASE):
            T_obj = (T_place if phase == PHASE_RELEASE else T) @ T_hand_object
        elif phase == PHASE_RETREAT:
            T_obj = T_place @ T_hand_object
        else:
            T_obj = T_obj_start
        wrists.append(T)
        closures.append(c)
        objects.append(T_obj)
        phases.append(phase)
    return _Script(wrists, np.array(closures), objects, np.array(phases, dtype=np.int8)), base_pose, scene


def _keypoint_surface_offsets(shape: HandShape) -> np.ndarray:
    """(21,) how far (m) each keypoint lies behind its own visible surface (0 for fingertips)."""
    offsets = np.zeros(21)
    offsets[0] = shape.forearm_radius_wrist * FLATTEN
    for name, ids in FINGER_KEYPOINTS.items():
        radii = shape.segment_radii[name]
        offsets[ids[0]] = radii[0] if name == "thumb" else shape.palm_radius * FLATTEN
        offsets[ids[1]], offsets[ids[2]] = radii[1], radii[2]
    return offsets


def keypoint_visibility(keypoints_cam: np.ndarray, keypoints_2d: np.ndarray, depth_m: np.ndarray,
                        mask: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(21,) bool: a hand pixel within 2 px of the keypoint's projection shows the keypoint's
    own surface, i.e. nothing lies more than VISIBILITY_TOLERANCE in front of it."""
    if keypoints_cam.shape != (21, 3) or keypoints_2d.shape != (21, 2):
        raise ValueError("keypoints_cam (21, 3) and keypoints_2d (21, 2) expected")
    h, w = depth_m.shape
    r = VISIBILITY_SEARCH_PX
    du, dv = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1))
    u = np.round(keypoints_2d[:, 0])[:, None] + du.ravel()[None]
    v = np.round(keypoints_2d[:, 1])[:, None] + dv.ravel()[None]
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    ui = np.clip(u, 0, w - 1).astype(int)
    vi = np.clip(v, 0, h - 1).astype(int)
    nearest_allowed = keypoints_cam[:, 2:3] - offsets[:, None] - VISIBILITY_TOLERANCE
    ok = inside & mask[vi, ui] & (depth_m[vi, ui] >= nearest_allowed)
    return ok.any(axis=1)


TIP_TRACE_START = 0.05
"""Tip-surface rays start this far from the camera (m): always outside the hand."""


def tip_surface_points(sdf: HandSDF, fingertip_centres: np.ndarray) -> np.ndarray:
    """(2, 3) visible surface points of the thumb and index tips, camera frame.

    Definition: the first point where the camera ray through the centre of the fingertip's end
    sphere meets that finger's own surface (its phalanges, blended as in the hand field;
    other fingers, the palm and objects ignored). It is what a depth lookup at the
    fingertip's image position returns when nothing else hides it; whether something does is
    `tip_surface_visible`. fingertip_centres: (2, 3) thumb, index.
    """
    if fingertip_centres.shape != (2, 3):
        raise ValueError(f"fingertip_centres must be (2, 3), got {fingertip_centres.shape}")
    dist = np.linalg.norm(fingertip_centres, axis=1)
    unit = fingertip_centres / dist[:, None]
    points = np.zeros((2, 3))
    for finger in (0, 1):
        field_ = lambda p, f=finger: sdf.finger_distance(p, f)  # noqa: E731
        s = sphere_trace(field_, unit[finger : finger + 1], np.array([TIP_TRACE_START]), dist[finger : finger + 1])
        points[finger] = unit[finger] * (s[0] if np.isfinite(s[0]) else dist[finger])
    return points


def _dolly_to_distance(scene: scene_mod.TabletopScene, script: _Script, distance: float) -> scene_mod.TabletopScene:
    """Move the camera along its axis so the wrist's depth range is centred on `distance`."""
    T_cam_world = scene.T_cam_world
    wrist_z = np.array([(T_cam_world @ T)[2, 3] for T in script.T_world_hand])
    shift = distance - 0.5 * (wrist_z.min() + wrist_z.max())
    T_world_cam = scene.T_world_cam.copy()
    T_world_cam[:3, 3] -= shift * T_world_cam[:3, 2]
    return replace(scene, T_world_cam=T_world_cam)


def _condition_style(config: SynthEpisodeConfig, skeleton_cam: HandSkeleton, cuff_start: float,
                     sleeve_albedo: np.ndarray) -> RenderStyle:
    conditions = config.conditions
    sleeve = (Sleeve(skeleton_cam.keypoints[0], skeleton_cam.forearm_dir, cuff_start, sleeve_albedo)
              if conditions.detached_forearm else None)
    return RenderStyle(exposure=cond.OVEREXPOSURE_GAIN if conditions.overexposed else 1.0, sleeve=sleeve)


def render_episode(config: SynthEpisodeConfig, frames: Sequence[int] | None = None,
                   T_ref_view: np.ndarray | None = None) -> SynthEpisode:
    """Render an episode deterministically from its config.

    frames: render only these frame indices (the episode then holds just them, in this order;
    each is exactly the frame the whole episode would have): for quick looks and tests.
    T_ref_view: render the same episode (scene, hand, motion) as a second camera sees it, posed at
    this 4x4 transform in the config's own camera frame (maps the second camera's points into the
    first's); every array is then in the second camera's frame and pixels. For multi-camera tests.
    """
    rng = np.random.default_rng(config.seed)
    camera = config.camera
    scene, start, goal, view_h, right_h, distance = _sample_scene(config, rng)
    script, base_pose, scene = _script(config, rng, scene, start, goal, view_h, right_h)
    scene = _dolly_to_distance(scene, script, distance)
    if T_ref_view is not None:
        scene = replace(scene, T_world_cam=scene.T_world_cam @ np.asarray(T_ref_view, dtype=np.float64))
    T_cam_world = scene.T_cam_world
    offsets = _keypoint_surface_offsets(HandShape())
    frame_ids = list(range(config.n_frames)) if frames is None else [int(f) for f in frames]
    if any(not 0 <= f < config.n_frames for f in frame_ids):
        raise ValueError(f"frames must lie in [0, {config.n_frames}), got {frame_ids}")
    conditions = config.conditions
    shape = HandShape(forearm_length=cond.BORDER_FOREARM_LENGTH_M) if conditions.arm_from_border else HandShape()
    episode_rng = np.random.default_rng([config.seed, cond.CONDITION_STREAM, 2])
    cuff_start = episode_rng.uniform(*cond.CUFF_START_RANGE_M)
    cuff_width = episode_rng.uniform(*cond.CUFF_WIDTH_RANGE_M)
    sleeve_albedo = cond.SLEEVE_PALETTE[episode_rng.integers(len(cond.SLEEVE_PALETTE))]
    noise_model = config.depth_noise_model or D415NoiseModel()
    rays = np.stack([*ray_grid(camera), np.ones((camera.height, camera.width))], axis=-1)

    n, h, w = len(frame_ids), camera.height, camera.width
    color = np.zeros((n, h, w, 3), np.uint8)
    depth = np.zeros((n, h, w), np.float32)
    mask = np.zeros((n, h, w), bool)
    keypoints_cam = np.zeros((n, 21, 3))
    keypoints_2d = np.zeros((n, 21, 2))
    visible = np.zeros((n, 21), bool)
    tips = np.zeros((n, 2, 3))
    tips_visible = np.zeros((n, 2), bool)
    centres = np.zeros((n, 2, 3))
    T_cam_gripper = np.zeros((n, 4, 4))
    width = np.zeros(n)
    T_cam_object = np.zeros((n, 4, 4))
    object_mask = np.zeros((n, h, w), bool)
    forearm_mask = np.zeros((n, h, w), bool)
    invalid_depth = np.zeros((n, h, w), bool)
    flying_depth = np.zeros((n, h, w), bool)
    skeletons = []
    for t, frame_index in enumerate(frame_ids):
        frame_rng = np.random.default_rng([config.seed, frame_index])
        skeleton = pose_hand(replace(base_pose, pinch_closure=float(script.closure[frame_index])), config.hand_side, shape)
        skeleton_cam = skeleton.transformed(T_cam_world @ script.T_world_hand[frame_index])
        sdf = build_hand_sdf(skeleton_cam)
        frame_scene = scene_mod.with_object_pose(scene, 0, script.T_world_object[frame_index])
        style = _condition_style(config, skeleton_cam, cuff_start, sleeve_albedo)
        frame = render_frame(camera, frame_scene, sdf, config.lighting, frame_rng, style)
        color[t], mask[t], object_mask[t] = frame.color, frame.mask, frame.object_mask
        sensed = (apply_depth_noise(frame.depth_m, frame.color, camera.fx, frame_rng, config.depth_noise_model)
                  if config.depth_noise else frame.depth_m)
        axial = cond.arm_axial_coordinate(frame.hand_depth_m, rays, cond.ArmFrame(skeleton_cam.keypoints[0], skeleton_cam.forearm_dir))
        forearm_mask[t] = cond.forearm_pixels(frame.mask, axial)
        condition_rng = np.random.default_rng([config.seed, frame_index, cond.CONDITION_STREAM])
        if conditions.silhouette_band:
            sensed = cond.silhouette_band_depth(sensed, frame.mask, forearm_mask[t], frame.hand_depth_m,
                                                frame.scene_depth_m, condition_rng)
        if conditions.detached_forearm:
            sensed = np.where(cond.cuff_band(frame.mask, axial, cuff_start, cuff_width), 0.0, sensed).astype(np.float32)
        depth[t] = sensed
        sigma = depth_sigma(frame.depth_m, camera.fx, noise_model) if config.depth_noise else np.zeros((h, w))
        invalid_depth[t], flying_depth[t] = cond.depth_artifact_truth(frame.depth_m, sensed, sigma)
        keypoints_cam[t] = skeleton_cam.keypoints
        keypoints_2d[t] = project_points(skeleton_cam.keypoints, camera)[0]
        visible[t] = keypoint_visibility(keypoints_cam[t], keypoints_2d[t], frame.depth_m, frame.mask, offsets)
        centres[t] = fingertip_cap_centres(skeleton_cam)
        tips[t] = tip_surface_points(sdf, centres[t])
        uv = np.round(project_points(tips[t], camera)[0]).astype(int)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        uvc = np.clip(uv, 0, [w - 1, h - 1])
        tips_visible[t] = inside & frame.mask[uvc[:, 1], uvc[:, 0]] & (
            np.abs(frame.depth_m[uvc[:, 1], uvc[:, 0]] - tips[t, :, 2]) < TIP_VISIBLE_TOLERANCE)
        T_cam_gripper[t], width[t] = gripper_frame(tips[t], keypoints_cam[t])
        T_cam_object[t] = T_cam_world @ script.T_world_object[frame_index]
        skeletons.append(skeleton_cam)
    wrist_z = keypoints_cam[:, 0, 2]
    lo, hi = config.distance_range
    if wrist_z.min() < lo - 0.05 or wrist_z.max() > hi + 0.05:
        logger.warning("seed %d: wrist depth %.2f–%.2f m leaves distance_range %s",
                       config.seed, wrist_z.min(), wrist_z.max(), config.distance_range)
    return SynthEpisode(
        config=config,
        camera=camera,
        timestamps=np.asarray(frame_ids, dtype=np.float64) / config.fps,
        color=color,
        depth_m=depth,
        mask=mask,
        keypoints_cam=keypoints_cam.astype(np.float32),
        keypoints_2d=keypoints_2d.astype(np.float32),
        visible=visible,
        tip_surface_cam=tips.astype(np.float32),
        tip_surface_visible=tips_visible,
        fingertip_centre_cam=centres.astype(np.float32),
        T_cam_gripper=T_cam_gripper.astype(np.float32),
        gripper_width=width.astype(np.float32),
        phase=script.phase[frame_ids],
        T_cam_object=T_cam_object.astype(np.float32),
        object_kind=scene.objects[0].kind,
        object_size=scene.objects[0].size.astype(np.float32),
        T_world_cam=scene.T_world_cam.astype(np.float32),
        hand_side=config.hand_side,
        object_mask=object_mask,
        forearm_mask=forearm_mask,
        invalid_depth=invalid_depth,
        flying_depth=flying_depth,
        skeletons_cam=skeletons,
    )
