"""Generated benchmark data: render synthetic episodes with ground truth and run the pipeline on them.

The ground truth sidecar (`<episode>/ground_truth/`) is read here and only here: the pipeline
itself never looks at it, so the benchmark measures what a user would get on real captures.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from ved_data.pipeline import RunReport, run_episodes
from ved_data.recipe import Recipe, load_recipe
from ved_data.stages.base import RunOptions
from ved_data.workspace import Workspace

logger = logging.getLogger(__name__)

GROUND_TRUTH_DIR = "ground_truth"


@dataclass
class GroundTruth:
    """What the generator knows about one episode (see the sidecar's README.txt)."""

    keypoints_cam: np.ndarray
    keypoints_2d: np.ndarray
    visible: np.ndarray
    tip_surface_cam: np.ndarray
    T_cam_gripper: np.ndarray
    gripper_width: np.ndarray
    phase: np.ndarray
    mask: np.ndarray
    tip_surface_visible: np.ndarray
    """(T, 2) bool: the thumb-tip / index-tip surface point is seen in the depth image."""
    pixels: dict | None = None
    """Per-pixel truth of ground_truth/pixels.npz (object_mask, forearm_mask, invalid_depth,
    flying_depth, conditions), None for episodes written without it (the bundled example)."""

    @property
    def conditions(self) -> tuple[str, ...] | None:
        """The hard conditions the episode was rendered with; None when unknown (no pixels.npz)."""
        return None if self.pixels is None else self.pixels["conditions"]

    @property
    def grasp_point(self) -> np.ndarray:
        """(T, 3): midpoint of the thumb-tip and index-tip surface points (the benchmark's definition)."""
        return self.tip_surface_cam.mean(axis=1)


def load_ground_truth(episode_folder: Path) -> GroundTruth:
    from ved_data.synth.writer import load_pixel_truth

    folder = Path(episode_folder) / GROUND_TRUTH_DIR
    with np.load(folder / "ground_truth.npz") as data:
        arrays = {k: data[k] for k in data.files}
    with np.load(folder / "masks.npz") as data:
        shape = tuple(int(s) for s in data["mask_shape"])
        mask = np.unpackbits(data["mask_packed"], count=int(np.prod(shape))).astype(bool).reshape(shape)
    return GroundTruth(
        keypoints_cam=arrays["keypoints_cam"].astype(np.float64),
        keypoints_2d=arrays["keypoints_2d"].astype(np.float64),
        visible=arrays["visible"].astype(bool),
        tip_surface_cam=arrays["tip_surface_cam"].astype(np.float64),
        T_cam_gripper=arrays["T_cam_gripper"].astype(np.float64),
        gripper_width=arrays["gripper_width"].astype(np.float64),
        phase=arrays["phase"].astype(np.int8),
        mask=mask,
        tip_surface_visible=arrays["tip_surface_visible"].astype(bool),
        pixels=load_pixel_truth(episode_folder),
    )


CONDITION_EPISODE_OFFSET = 1000
"""Condition episodes draw their scene from dataset index CONDITION_EPISODE_OFFSET + k, so the
plain episodes 0..n-1 stay exactly those of the benchmark before conditions existed."""
ALL_CONDITIONS = "all_conditions"
"""Group name of the episodes rendered with every hard condition at once."""


def condition_sets() -> list[tuple[str, tuple[str, ...]]]:
    """(group name, condition names) of the hard episodes: each condition alone, then all."""
    from ved_data.synth.conditions import CONDITION_NAMES

    return [(name, (name,)) for name in CONDITION_NAMES] + [(ALL_CONDITIONS, CONDITION_NAMES)]


def generate_benchmark_episodes(
    root: Path, n_episodes: int, n_frames: int, depth_noise: bool, seed: int, fps: float = 10.0,
    condition_episodes: int = 0,
) -> list[Path]:
    """Varied episodes (poses, objects, distance 0.4–1.0 m, occlusion) with noise forced on or off,
    plus `condition_episodes` episodes per hard real-capture condition (ved_data.synth.conditions)
    and as many with all of them at once, named cond_<group>_XXX.

    Every episode is written with its per-pixel truth (ground_truth/pixels.npz), which the
    pipeline never reads. The scripted motion spans the episode's frames, so at a higher `fps`
    pass proportionally more frames for the same motion over the same duration (e.g. 30 fps:
    3x the frames of 10 fps).
    """
    from ved_data.synth import SynthEpisodeConfig, render_episode, write_episode
    from ved_data.synth.conditions import Conditions
    from ved_data.synth.writer import dataset_episode_config

    base = SynthEpisodeConfig(n_frames=n_frames, fps=fps)
    jobs = [(f"synth_{index:03d}", replace(dataset_episode_config(base, seed, index), depth_noise=depth_noise))
            for index in range(n_episodes)]
    for k, (group, names) in enumerate(condition_sets()):
        for index in range(condition_episodes):
            config = dataset_episode_config(base, seed, CONDITION_EPISODE_OFFSET + k * condition_episodes + index)
            jobs.append((f"cond_{group}_{index:03d}",
                         replace(config, depth_noise=depth_noise, conditions=Conditions.from_names(names))))
    folders = []
    for number, (name, config) in enumerate(jobs, start=1):
        folder = Path(root) / name
        logger.info("rendering benchmark episode %d/%d %s (%d frames)", number, len(jobs), name, n_frames)
        write_episode(render_episode(config), folder, pixel_truth=True)
        folders.append(folder)
    return folders


def run_benchmark(
    stages: Sequence[str],
    evaluate,
    episodes: int,
    frames: int,
    depth_noise: bool,
    seed: int,
    fps: float = 10.0,
    include_example: Path | None = None,
    workdir: Path | None = None,
    condition_episodes: int = 0,
) -> dict:
    """Render episodes into a temporary folder, run `stages` on them (and the example episodes),
    and return `evaluate(folders, report)` with the settings added."""
    import tempfile

    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        root = Path(tmp)
        folders = generate_benchmark_episodes(root / "raw", episodes, frames, depth_noise, seed, fps,
                                              condition_episodes)
        if include_example is not None:
            folders += sorted(p for p in Path(include_example).iterdir() if (p / GROUND_TRUTH_DIR).is_dir())
        figures = evaluate(folders, run_stages(folders, root / "ws", stages))
    figures.update({"depth_noise": depth_noise, "seed": seed, "generated_episodes": episodes,
                    "frames_per_episode": frames, "generated_fps": fps,
                    "condition_episodes_per_group": condition_episodes})
    return figures


def run_stages(folders: Sequence[Path], workspace: Path, stages: Sequence[str], recipe: Recipe | None = None) -> RunReport:
    recipe = recipe or load_recipe("pour_balls")
    return run_episodes(Workspace(workspace), list(folders), list(stages), recipe, RunOptions())


def percentile_figures(name: str, values: np.ndarray, tail: int = 90) -> dict[str, float]:
    """{name_median, name_p<tail>} of the finite values (NaN when there are none); tail 10 for
    figures where the low end is the bad one (coverage)."""
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return {f"{name}_median": float("nan"), f"{name}_p{tail}": float("nan")}
    return {f"{name}_median": float(np.median(values)), f"{name}_p{tail}": float(np.percentile(values, tail))}
