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
turns back). Object, goal, home pose and the turning angles are drawn per episode, so the scene
(object on the table or in the gripper, the goal patch) always tells the task state, while the
CER's height, yaw and width tell it too — the shortcut the diagnostic measures. Actions are the
next frame's CER pose and width (absolute, as the export writes), held at the last frame;
approach and retreat are recovery-eligible, as the phases stage marks free-space motion.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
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
TABLE_STEP_M = 0.0125
CUBE_SIDE_M = 0.04
CUBE_STEP_M = 0.005
GOAL_HALF_M = 0.04
OPEN_WIDTH_M = 0.08
CLOSED_WIDTH_M = CUBE_SIDE_M  # the fingers touch the cube
HOVER_M = 0.08  # pre-grasp height of the grasp point above the cube centre
# Frames per phase: approach, grasp, transport, release, retreat.
PHASE_FRAMES = (14, 5, 14, 4, 10)
POSITION_NOISE_M = 0.001  # per-frame sensor noise on the scene points
TILT_MAX_DEG = 6.0
CUBE_RGB, TAPPED_RGB = (0.8, 0.1, 0.1), (0.85, 0.45, 0.1)
VARIANTS = ("carry", "tap")


@dataclass(frozen=True)
class EfrTaskConfig:
    """Size of the generated task."""

    episodes: int = 24
    seed: int = 0
    num_points: int = 3072
    variant: str = "carry"
    """"carry": the cube travels with the gripper (the scene shows progress plainly). "tap": the gripper
    closes on the cube and goes to the goal patch without it; only the cube's colour (red, then
    orange once touched) shows progress in the scene, while the CER's width and yaw show it plainly."""


def _yaw(angle: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations about the camera's z axis (the gripper's approach axis points into the table)."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros((len(angle), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def _segment(start: np.ndarray, end: np.ndarray, frames: int, lift: float = 0.0) -> np.ndarray:
    """(frames, 3) positions from start to end (end excluded... included at the last frame), optionally arched up by `lift`."""
    s = np.linspace(0.0, 1.0, frames + 1)[1:]
    path = start[None] + s[:, None] * (end - start)[None]
    path[:, 2] -= lift * 4 * s * (1 - s)  # up is -z (toward the camera)
    return path


def _table() -> tuple[np.ndarray, np.ndarray]:
    ticks = np.arange(-TABLE_HALF_M, TABLE_HALF_M + 1e-9, TABLE_STEP_M)
    x, y = (g.reshape(-1) for g in np.meshgrid(ticks, ticks - 0.05, indexing="ij"))
    xyz = np.stack([x, y, np.full_like(x, TABLE_DEPTH_M)], axis=1)
    rgb = np.tile([0.55, 0.45, 0.35], (len(xyz), 1)) + 0.05 * np.sin(40 * xyz[:, :1] + 25 * xyz[:, 1:2])
    return xyz, rgb


def _cube_template() -> np.ndarray:
    """(M, 3) surface points of the cube about its centre, on a 5 mm grid."""
    h = CUBE_SIDE_M / 2
    ticks = np.arange(-h, h + 1e-9, CUBE_STEP_M)
    grid = np.stack(np.meshgrid(ticks, ticks, ticks, indexing="ij"), axis=-1).reshape(-1, 3)
    on_surface = np.isclose(np.abs(grid), h).any(axis=1)
    return grid[on_surface]


def episode_trajectory(rng: np.random.Generator, variant: str = "carry") -> dict[str, np.ndarray]:
    """Per-frame CER poses (T, 4, 4), widths (T,), phases (T,), cube centres (T, 3), `touched` (T,) and the goal (3,)."""
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    cube_z = TABLE_DEPTH_M - CUBE_SIDE_M / 2
    cube = np.array([rng.uniform(-0.15, 0.0), rng.uniform(-0.15, 0.05), cube_z])
    goal = np.array([rng.uniform(0.05, 0.18), rng.uniform(-0.15, 0.05), cube_z])
    home = cube + np.array([rng.uniform(-0.06, 0.06), rng.uniform(-0.06, 0.06), -HOVER_M - rng.uniform(0.06, 0.10)])
    above_cube = cube + [0, 0, -HOVER_M]
    retreat_to = goal + np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), -HOVER_M - rng.uniform(0.04, 0.08)])
    yaw_home = rng.uniform(-0.2, 0.2)
    yaw_grasp = yaw_home + rng.uniform(0.5, 0.8)
    yaw_place = yaw_grasp + rng.uniform(0.5, 0.8)
    n_a, n_g, n_t, n_r, n_e = PHASE_FRAMES
    positions = [home[None], _segment(home, above_cube, n_a - 1), _segment(above_cube, cube, n_g),
                 _segment(cube, goal, n_t, lift=0.08), np.repeat(goal[None], n_r, axis=0), _segment(goal, retreat_to, n_e)]
    positions = np.concatenate(positions)[: sum(PHASE_FRAMES)]
    yaw = np.concatenate([np.linspace(yaw_home, yaw_grasp, n_a), np.full(n_g, yaw_grasp), np.linspace(yaw_grasp, yaw_place, n_t),
                          np.full(n_r, yaw_place), np.linspace(yaw_place, yaw_home, n_e)])
    width = np.concatenate([np.full(n_a, OPEN_WIDTH_M), np.linspace(OPEN_WIDTH_M, CLOSED_WIDTH_M, n_g), np.full(n_t, CLOSED_WIDTH_M),
                            np.linspace(CLOSED_WIDTH_M, OPEN_WIDTH_M, n_r), np.full(n_e, OPEN_WIDTH_M)])
    phase = np.repeat([int(p) for p in Phase], PHASE_FRAMES)
    carried = (phase == Phase.TRANSPORT) | ((phase == Phase.GRASP) & (np.arange(len(phase)) == n_a + n_g - 1))
    cube_at = np.where(phase[:, None] <= Phase.GRASP, cube, goal)
    cube_at[carried] = positions[carried]
    touched = phase >= Phase.TRANSPORT
    if variant == "tap":
        cube_at[:] = cube
    # A hand is never exactly level: a slow wobble of a few degrees about the camera's x and y axes.
    # (It also keeps every rotation component's variance above zero for lerobot's mean/std normalization.)
    frames = np.arange(len(phase))
    wobble = np.zeros((len(phase), 3))
    for axis in (0, 1):
        amplitude, period, offset = np.deg2rad(rng.uniform(2, TILT_MAX_DEG)), rng.uniform(20, 40), rng.uniform(0, 2 * np.pi)
        wobble[:, axis] = amplitude * np.sin(2 * np.pi * frames / period + offset)
    rotations = _yaw(yaw) @ axis_angle_to_matrix(wobble)
    return {"T": make_pose(rotations, positions), "width": width, "phase": phase, "cube": cube_at, "touched": touched, "goal": goal}


def write_task_dataset(root: Path, repo_id: str, config: EfrTaskConfig) -> Path:
    """Write `config.episodes` generated episodes as a ved-data LeRobot dataset at `root` (must not exist)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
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
    table_xyz, table_rgb = _table()
    cube_template = _cube_template()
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
            colours = np.concatenate([table_colours, np.tile(TAPPED_RGB if tapped else CUBE_RGB, (len(cube_template), 1))])
            scene = np.concatenate([table_xyz, cube_template + episode["cube"][t]])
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
