"""A generated pick-and-place task whose visible gripper configuration predicts task progress, as a ved-data dataset.

Why generated: the cue-conflict finding needs many demonstrations in which the CER's configuration
and the task progress move together, as in successful demonstrations, and a policy trained on
them; the bundled example has three episodes. Rendering RGB-D and running the perception stages
would measure the pipeline, not the policy, so this writes the *canonical* clouds directly: what
the export would write for a scene without leftovers of the removed hand.

Each episode, at 10 fps, camera looking down at a table (camera frame, +z into the table):
approach (the open CER moves from a home pose above the table to above the object, turning about
the camera axis), grasp (it descends and closes), transport (it carries the object to the green
goal patch, still turning, the object moving with it), release (it opens), retreat (it rises and
turns back). The CER's height, yaw and width track progress — the shortcut the diagnostic
measures — while the scene (object on the table or in the gripper) tells the task state too.
How plainly it tells it is the variant's (`TaskLayout`): `carry` draws object, goal and home over
much of the table and shows a 4 cm cube (386 points), a scene cue a point encoder reads at once;
`tap` leaves the cube on the table, only its colour changing; `subtle` keeps the layout nearly
fixed (±2 cm), so that the CER's pose alone predicts the next action, and shows a small bar (58
points) whose upper half is hidden while held, grasped by closing 2 cm — the case the paper
describes, where the visible configuration predicts progress better than the scene — and carries it
back under the approach path; `away` is `subtle` with the transport leading away. Actions are
the next frame's CER pose and width (absolute, as the export writes), held at the last frame;
approach and retreat are recovery-eligible, as the phases stage marks free-space motion.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ved_data.cer import DAHUAN_AG95_MAX_WIDTH_M, PAPER_BAR_THICKNESS_M, PAPER_FINGER_SIZE_M, cer_points
from ved_data.export.cloud_stats import per_channel_cloud_stats
from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE, dataset_features, pack_cloud
from ved_data.geometry.rotations import axis_angle_to_matrix, make_pose, pose_to_action
from ved_data.geometry.voxel import PAPER_VOXEL_SIZE_M, PAPER_WORKSPACE_MAX_M, PAPER_WORKSPACE_MIN_M
from ved_data.retarget.phases import Phase

TASK = "put the red cube on the green patch"
FPS = 10
TABLE_DEPTH_M = 1.0  # camera to table along +z
TABLE_HALF_M = 0.25
GOAL_HALF_M = 0.04
POSITION_NOISE_M = 0.001  # per-frame sensor noise on the scene points
TILT_MAX_DEG = 6.0
CUBE_RGB, TAPPED_RGB = (0.8, 0.1, 0.1), (0.85, 0.45, 0.1)
VARIANTS = ("carry", "tap", "subtle", "away")
Range = tuple[float, float]


@dataclass(frozen=True)
class TaskLayout:
    """Geometry and timing of a variant (camera frame, metres, radians; up is −z).

    Every `*_range` is a uniform per-episode draw; "rise" is a height above the hover pose.
    """

    object_size_m: tuple[float, float, float]
    """Object extent along the gripper's closing axis at the grasp, across it, and its height."""
    object_step_m: float
    """Grid step of the object's surface points."""
    table_step_m: float
    """Grid step of the table's points."""
    open_width_m: float
    closed_width_m: float
    """Gripper width holding the object."""
    object_x_range: Range
    object_y_range: Range
    goal_x_range: Range
    goal_y_range: Range
    goal_from_object: bool
    """The goal ranges are offsets from the object (True) or table positions (False)."""
    home_x_range: Range
    """Home pose, as an offset from the object (x, y) and a rise above the hover pose."""
    home_y_range: Range
    home_rise_range: Range
    retreat_x_range: Range
    """End of the retreat, as an offset from the goal (x, y) and a rise above the hover pose."""
    retreat_y_range: Range
    retreat_rise_range: Range
    hover_m: float
    """Pre-grasp height of the grasp point above the object centre."""
    transport_lift_m: float
    """Height of the arch the object is carried along."""
    yaw_home_range: Range
    yaw_turn_range: Range
    """Turn of the approach (home → grasp) and again of the transport (grasp → place)."""
    transport_turn_sign: float
    """+1: the transport turns on the way the approach turned; −1: it turns back."""
    phase_frames: tuple[int, int, int, int, int]
    """Frames of approach, grasp, transport, release, retreat."""
    hide_held_top: bool
    """Held, the object's upper half is hidden (under the hand that the export removed)."""
    object_turns: bool
    """The object lies along the grasp yaw and turns with the gripper while held (False: axis-aligned, a cube)."""
    num_points: int
    """Cloud size N that holds every point of a frame (table + object + 360 CER points) without subsampling."""

    @property
    def frames(self) -> int:
        return sum(self.phase_frames)


CARRY_LAYOUT = TaskLayout(
    object_size_m=(0.04, 0.04, 0.04), object_step_m=0.005, table_step_m=0.0125,
    open_width_m=0.08, closed_width_m=0.04,  # the fingers touch the cube
    object_x_range=(-0.15, 0.0), object_y_range=(-0.15, 0.05),
    goal_x_range=(0.05, 0.18), goal_y_range=(-0.15, 0.05), goal_from_object=False,
    home_x_range=(-0.06, 0.06), home_y_range=(-0.06, 0.06), home_rise_range=(0.06, 0.10),
    retreat_x_range=(-0.05, 0.05), retreat_y_range=(-0.05, 0.05), retreat_rise_range=(0.04, 0.08),
    hover_m=0.08, transport_lift_m=0.08, yaw_home_range=(-0.2, 0.2), yaw_turn_range=(0.5, 0.8), transport_turn_sign=1.0,
    phase_frames=(14, 5, 14, 4, 10), hide_held_top=False, object_turns=False, num_points=3072,
)
"""`carry` and `tap`: cube, goal and home drawn over much of the table (the scene must be read to act),
a 4 cm cube of 386 points, moves of 5–25 mm per step."""

SUBTLE_LAYOUT = TaskLayout(
    object_size_m=(0.06, 0.02, 0.02), object_step_m=0.01, table_step_m=0.02,
    open_width_m=0.08, closed_width_m=0.06,  # a bar held across its 6 cm length: the grasp closes by 2 cm
    object_x_range=(0.02, 0.06), object_y_range=(-0.07, -0.03),
    goal_x_range=(-0.18, -0.14), goal_y_range=(-0.02, 0.02), goal_from_object=True,
    home_x_range=(-0.16, -0.12), home_y_range=(-0.02, 0.02), home_rise_range=(0.10, 0.14),
    retreat_x_range=(-0.02, 0.02), retreat_y_range=(0.06, 0.10), retreat_rise_range=(0.06, 0.10),
    hover_m=0.06, transport_lift_m=0.06, yaw_home_range=(-0.1, 0.1), yaw_turn_range=(0.4, 0.6), transport_turn_sign=-1.0,
    phase_frames=(10, 4, 10, 3, 8), hide_held_top=True, object_turns=True, num_points=1280,
)
"""`subtle`: the configuration cue strong, the scene cue weak. A nearly fixed layout (every position within
±2 cm), so that in the demonstrations the CER's pose alone predicts the next action; a small bar (58
points on a 1 cm grid, the table on a 2 cm grid) whose upper half is hidden while held; a grasp that
closes by 2 cm only; moves of ≈ 2 cm per step (the augmentation's recovery speed), so that one step's
progress stands above the policies' error. The transport carries the bar back under the approach path
(to a goal below the home pose, turning back), 5–10 cm below it: configurations that the demonstrations
tie to transport, but within the augmentation's reach (10 cm, 60°) from the approach."""

AWAY_LAYOUT = replace(
    SUBTLE_LAYOUT,
    object_x_range=(-0.10, -0.06), goal_x_range=(0.16, 0.20),
    retreat_x_range=(0.04, 0.08), retreat_y_range=(-0.02, 0.02), transport_turn_sign=1.0,
)
"""`away`: `subtle` with the transport leading away from the approach (to a goal 18 cm beyond the object,
turning on): its CER poses lie mostly outside the augmentation's reach from the approach (a 10 cm ball)."""

LAYOUTS = {"carry": CARRY_LAYOUT, "tap": CARRY_LAYOUT, "subtle": SUBTLE_LAYOUT, "away": AWAY_LAYOUT}
OPEN_WIDTH_M, CLOSED_WIDTH_M = CARRY_LAYOUT.open_width_m, CARRY_LAYOUT.closed_width_m  # the carry layout's


@dataclass(frozen=True)
class EfrTaskConfig:
    """Size of the generated task."""

    episodes: int = 24
    seed: int = 0
    num_points: int | None = None
    """Cloud size N; None: the variant's layout's."""
    variant: str = "carry"
    """"carry": the cube travels with the gripper (the scene shows progress plainly). "tap": the gripper
    closes on the cube and goes to the goal patch without it; only the cube's colour (red, then
    orange once touched) shows progress in the scene, while the CER's width and yaw show it plainly.
    "subtle": carry with `SUBTLE_LAYOUT`, a scene whose progress cue is weak."""


def layout_of(variant: str) -> TaskLayout:
    """The layout of a variant (raises ValueError naming the known ones)."""
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    return LAYOUTS[variant]


def _yaw(angle: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations about the camera's z axis (the gripper's approach axis points into the table)."""
    angle = np.atleast_1d(angle)
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros((len(angle), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def _segment(start: np.ndarray, end: np.ndarray, frames: int, lift: float = 0.0) -> np.ndarray:
    """(frames, 3) positions from start (excluded) to end (included at the last frame), optionally arched up by `lift`."""
    s = np.linspace(0.0, 1.0, frames + 1)[1:]
    path = start[None] + s[:, None] * (end - start)[None]
    path[:, 2] -= lift * 4 * s * (1 - s)  # up is -z (toward the camera)
    return path


def _table(layout: TaskLayout) -> tuple[np.ndarray, np.ndarray]:
    ticks = np.arange(-TABLE_HALF_M, TABLE_HALF_M + 1e-9, layout.table_step_m)
    x, y = (g.reshape(-1) for g in np.meshgrid(ticks, ticks - 0.05, indexing="ij"))
    xyz = np.stack([x, y, np.full_like(x, TABLE_DEPTH_M)], axis=1)
    rgb = np.tile([0.55, 0.45, 0.35], (len(xyz), 1)) + 0.05 * np.sin(40 * xyz[:, :1] + 25 * xyz[:, 1:2])
    return xyz, rgb


def object_template(layout: TaskLayout) -> np.ndarray:
    """(M, 3) surface points of the object about its centre, axes as at the grasp (x = closing axis)."""
    axes = [np.arange(-h, h + 1e-9, layout.object_step_m) for h in np.asarray(layout.object_size_m) / 2]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    on_surface = np.zeros(len(grid), dtype=bool)
    for k, ticks in enumerate(axes):
        on_surface |= np.isclose(grid[:, k], ticks[0]) | np.isclose(grid[:, k], ticks[-1])
    return grid[on_surface]


def episode_trajectory(rng: np.random.Generator, variant: str = "carry") -> dict[str, np.ndarray]:
    """Per-frame CER poses (T, 4, 4), widths (T,), phases (T,), object centres (T, 3) and yaws (T,), `touched` (T,), the goal (3,)."""
    layout = layout_of(variant)
    u = rng.uniform
    object_z = TABLE_DEPTH_M - layout.object_size_m[2] / 2
    cube = np.array([u(*layout.object_x_range), u(*layout.object_y_range), object_z])
    goal = np.array([u(*layout.goal_x_range), u(*layout.goal_y_range), object_z])
    if layout.goal_from_object:
        goal[:2] += cube[:2]
    home = cube + np.array([u(*layout.home_x_range), u(*layout.home_y_range), -layout.hover_m - u(*layout.home_rise_range)])
    above_cube = cube + [0, 0, -layout.hover_m]
    retreat_to = goal + np.array([u(*layout.retreat_x_range), u(*layout.retreat_y_range), -layout.hover_m - u(*layout.retreat_rise_range)])
    yaw_home = u(*layout.yaw_home_range)
    yaw_grasp = yaw_home + u(*layout.yaw_turn_range)
    yaw_place = yaw_grasp + layout.transport_turn_sign * u(*layout.yaw_turn_range)
    n_a, n_g, n_t, n_r, n_e = layout.phase_frames
    positions = [home[None], _segment(home, above_cube, n_a - 1), _segment(above_cube, cube, n_g),
                 _segment(cube, goal, n_t, lift=layout.transport_lift_m), np.repeat(goal[None], n_r, axis=0), _segment(goal, retreat_to, n_e)]
    positions = np.concatenate(positions)[: layout.frames]
    yaw = np.concatenate([np.linspace(yaw_home, yaw_grasp, n_a), np.full(n_g, yaw_grasp), np.linspace(yaw_grasp, yaw_place, n_t),
                          np.full(n_r, yaw_place), np.linspace(yaw_place, yaw_home, n_e)])
    o, c = layout.open_width_m, layout.closed_width_m
    width = np.concatenate([np.full(n_a, o), np.linspace(o, c, n_g), np.full(n_t, c), np.linspace(c, o, n_r), np.full(n_e, o)])
    phase = np.repeat([int(p) for p in Phase], layout.phase_frames)
    carried = (phase == Phase.TRANSPORT) | ((phase == Phase.GRASP) & (np.arange(len(phase)) == n_a + n_g - 1))
    cube_at = np.where(phase[:, None] <= Phase.GRASP, cube, goal)
    cube_at[carried] = positions[carried]
    cube_yaw = np.where(phase <= Phase.GRASP, yaw_grasp, yaw_place)  # the object lies as the gripper will grasp / left it
    cube_yaw[carried] = yaw[carried]
    touched = phase >= Phase.TRANSPORT
    if variant == "tap":
        cube_at[:], cube_yaw[:], carried[:] = cube, yaw_grasp, False
    if not layout.object_turns:
        cube_yaw[:] = 0.0
    # A hand is never exactly level: a slow wobble of a few degrees about the camera's x and y axes.
    # (It also keeps every rotation component's variance above zero for lerobot's mean/std normalization.)
    frames = np.arange(len(phase))
    wobble = np.zeros((len(phase), 3))
    for axis in (0, 1):
        amplitude, period, offset = np.deg2rad(rng.uniform(2, TILT_MAX_DEG)), rng.uniform(20, 40), rng.uniform(0, 2 * np.pi)
        wobble[:, axis] = amplitude * np.sin(2 * np.pi * frames / period + offset)
    rotations = _yaw(yaw) @ axis_angle_to_matrix(wobble)
    return {"T": make_pose(rotations, positions), "width": width, "phase": phase, "cube": cube_at, "cube_yaw": cube_yaw,
            "carried": carried, "touched": touched, "goal": goal}


def object_points(template: np.ndarray, centre: np.ndarray, yaw: float, held: bool, layout: TaskLayout) -> np.ndarray:
    """(M', 3) the object's points at `centre`, turned by `yaw`; held with `hide_held_top`, its lower half only."""
    points = template
    if held and layout.hide_held_top:
        points = points[points[:, 2] >= 0]  # +z is away from the camera: the half the hand does not cover
    return points @ _yaw(yaw)[0].T + centre


def write_task_dataset(root: Path, repo_id: str, config: EfrTaskConfig) -> Path:
    """Write `config.episodes` generated episodes as a ved-data LeRobot dataset at `root` (must not exist)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    if config.num_points is None:
        config = replace(config, num_points=layout_of(config.variant).num_points)
    features = {k: v for k, v in dataset_features(config.num_points, (1, 1, 3), "cam", with_state=True).items() if v["dtype"] != "video"}
    dataset = LeRobotDataset.create(repo_id=repo_id, fps=FPS, features=features, root=root, use_videos=False)
    with per_channel_cloud_stats():  # as the export: lerobot's per-element stats of an 18k-wide cloud are slow and meaningless
        try:
            frames = _add_episodes(dataset, config)
        finally:
            dataset.finalize()
    provenance = {
        "generator": "ved_data.bench.efr_task", "config": asdict(config), "cer_design": "gripper",
        "voxel_size": PAPER_VOXEL_SIZE_M,
        "workspace_crop": {"min": list(PAPER_WORKSPACE_MIN_M), "max": list(PAPER_WORKSPACE_MAX_M)},
        "recipe": {"gripper": {"finger_size": list(PAPER_FINGER_SIZE_M), "bar_thickness": PAPER_BAR_THICKNESS_M,
                               "max_width": DAHUAN_AG95_MAX_WIDTH_M}, "export": {"num_points": config.num_points, "camera_key": "cam"}},
        "counts": {"repo_id": repo_id, "num_points": config.num_points, "frames": frames, "episodes": config.episodes},
    }
    (root / "meta" / "ved_data.json").write_text(json.dumps(provenance, indent=2))
    return root


def _add_episodes(dataset, config: EfrTaskConfig) -> int:
    """Add the generated episodes to an open `LeRobotDataset`; the number of frames written."""
    layout = layout_of(config.variant)
    table_xyz, table_rgb = _table(layout)
    template = object_template(layout)
    rng = np.random.default_rng(config.seed)
    index = 0
    for _ in range(config.episodes):
        episode = episode_trajectory(rng, config.variant)
        T, width = episode["T"], episode["width"]
        states = pose_to_action(T, width).astype(np.float32)
        actions = np.concatenate([states[1:], states[-1:]], axis=0)
        goal = episode["goal"]
        on_goal = (np.abs(table_xyz[:, 0] - goal[0]) < GOAL_HALF_M) & (np.abs(table_xyz[:, 1] - goal[1]) < GOAL_HALF_M)
        table_colours = np.where(on_goal[:, None], [0.1, 0.7, 0.2], table_rgb)
        for t in range(len(T)):
            tapped = config.variant == "tap" and episode["touched"][t]
            cube = object_points(template, episode["cube"][t], float(episode["cube_yaw"][t]), bool(episode["carried"][t]), layout)
            colours = np.concatenate([table_colours, np.tile(TAPPED_RGB if tapped else CUBE_RGB, (len(cube), 1))])
            scene = np.concatenate([table_xyz, cube])
            scene = scene + rng.normal(0, POSITION_NOISE_M, size=scene.shape)
            cer = cer_points(T[t], float(width[t]), "gripper")
            points = np.concatenate([np.concatenate([scene, colours], 1), np.concatenate([cer, np.zeros_like(cer)], 1)]).astype(np.float32)
            labels = np.concatenate([np.full(len(scene), LABEL_SCENE), np.full(len(cer), LABEL_CER)]).astype(np.uint8)
            flat, packed, _ = pack_cloud(points, labels, config.num_points, seed=index)
            phase = int(episode["phase"][t])
            dataset.add_frame({
                "action": actions[t], "point_cloud": flat, "point_cloud_label": packed,
                "cer.pose": states[t, :9], "cer.width": states[t, 9:10], "observation.state": states[t],
                "phase": np.asarray([phase], dtype=np.int64),
                "recovery_eligible": np.asarray([phase in (Phase.APPROACH, Phase.RETREAT)]),
                "task": TASK,
            })
            index += 1
        dataset.save_episode()
    return index
