"""Writing a ved-data LeRobot dataset: lerobot's own writer with ved-data's statistics and provenance.

Shared by the export stage (human episodes from the pipeline's artifacts) and the robot importer
(`ved_data.robot.episodes`, teleoperated robot episodes from a LeRobot dataset), so that both make
datasets with the same features, statistics and provenance — which is what lets lerobot's merge
take them together and the live canonicalizer read its settings from either.
"""

from __future__ import annotations

import json
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ved_data import __version__
from ved_data.export.episode_writer import create_bounded_dataset
from ved_data.export.lerobot_features import ACTION_NAMES
from ved_data.native_output import captured_native_output
from ved_data.recipe import Recipe

PROVENANCE_FILE = "meta/ved_data.json"

# The RGB videos' encoder, in lerobot's encoder settings. H.264 (libx264, "veryfast") instead of
# lerobot's default SVT-AV1: it encodes two to three times faster and lerobot's default loader decodes
# a random frame faster, at about the same size per frame and slightly lower PSNR (figures in
# docs/throughput.md). A keyframe every 2 frames, as lerobot's default, keeps random access cheap.
# Every ved-data dataset uses it (export, robot importer), so that lerobot can merge them.
VIDEO_ENCODER: dict[str, Any] = {"vcodec": "h264", "pix_fmt": "yuv420p", "g": 2, "crf": 23, "preset": "veryfast"}


def rgb_encoder():
    """lerobot's encoder config for `VIDEO_ENCODER` (lerobot records it in the dataset's info.json)."""
    from lerobot.configs import RGBEncoderConfig

    return RGBEncoderConfig(**VIDEO_ENCODER)


@contextmanager
def lerobot_dataset_writer(root: Path, repo_id: str, fps: int, features: dict[str, dict]) -> Iterator[Any]:
    """A new `LeRobotDataset` at `root` to `add_frame` / `save_episode` into; finalized on exit,
    with per-channel cloud statistics and `meta/stats.json` keys sorted (identical bytes per input).
    Its writer is lerobot's with bounded memory and no PNG round trip (`ved_data.export.episode_writer`)."""
    dataset = create_bounded_dataset(repo_id, fps, features, root, rgb_encoder=rgb_encoder())
    with captured_native_output("lerobot export"):
        try:
            yield dataset
        finally:
            dataset.finalize()
    sort_stats_keys(root)


def frame_targets(action: np.ndarray, phase: int, recovery_eligible: bool, task: str) -> dict[str, Any]:
    """The non-observation part of one frame: the absolute action, phase, eligibility and task."""
    return {
        "action": np.asarray(action, dtype=np.float32),
        "phase": np.asarray([phase], dtype=np.int64),
        "recovery_eligible": np.asarray([bool(recovery_eligible)]),
        "task": task,
    }


def write_provenance(root: Path, recipe: Recipe, variant: str, cer_design: str, state: str,
                     camera: dict[str, Any], counts: dict[str, Any], **extra: Any) -> None:
    """`meta/ved_data.json`: what made the dataset (the live canonicalizer reads its settings here)."""
    provenance = {
        "ved_data_version": __version__,
        "recipe_hash": recipe.digest(),
        "recipe": recipe.model_dump(mode="json"),
        "variant": variant,
        "cer_design": cer_design,
        "state": state,
        "camera": camera,
        "workspace_crop": {"min": list(recipe.workspace.min), "max": list(recipe.workspace.max)},
        "voxel_size": recipe.cloud.voxel_size,
        "action_names": ACTION_NAMES,
        "point_cloud_layout": "flattened (N, 6): xyz metres in the camera frame, rgb in [0, 1]; labels 0 pad, 1 scene, 2 CER",
        "counts": counts,
        **extra,
    }
    (root / PROVENANCE_FILE).write_text(json.dumps(provenance, indent=2))


def sort_stats_keys(root: Path) -> None:
    """Rewrite `meta/stats.json` with its keys sorted, so identical inputs give identical bytes.

    lerobot's `aggregate_stats` collects the feature keys in a set, so their order (and the file's
    bytes) changes from run to run with Python's string hashing. Written as lerobot writes it.
    """
    path = root / "meta" / "stats.json"
    if path.is_file():
        stats = json.loads(path.read_text())
        path.write_text(json.dumps(stats, indent=4, ensure_ascii=False, sort_keys=True))
