"""Offline configuration-decorrelation augmentation: write the augmented samples as a new dataset.

Why a layout of short episodes: a LeRobot action chunk is read from the *following frames of the
same episode*, so an augmented sample cannot be a lone frame — the frames after it must carry
its chunk. For a source frame t (recovery-eligible) and copy k, the variant episode is

    frames 0 .. S-1   observation at T̃ = r_0, r_1, ..., r_{S-1} (scene of frame t, CER moved,
                      state = that pose, width w_t), action r_1, ..., r_S = T_t (the recovery);
    frames S ..       the source frames t, t+1, ... copied unchanged, as many as the chunk needs:
                      chunk_size − S of them (cut at the episode's end),

so the chunk of frame 0, read by lerobot with `delta_timestamps`, is exactly what the on-the-fly
transform produces ([r_1 .. r_S, T_t+1, ...]). The later recovery frames are augmented states in
their own right (a gripper at r_k has to keep recovering); their chunks run past the variant's
end and are marked `action_is_pad` by lerobot (the loss of chunking policies masks them), which
keeps every variant at chunk_size frames instead of duplicating 19 demonstration frames each.
Frames S.. duplicate source frames; `meta/ved_data.json` lists per variant episode its source
episode/frame, copy and S, so a sampler can weight or skip them.

The dataset starts with every source episode unchanged, each followed by its variants.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ved_data.augment.config import AugmentConfig, AugmentError, dataset_geometry, load_provenance
from ved_data.augment.dataset import sample_rng
from ved_data.augment.render import chw_float_to_hwc_uint8
from ved_data.augment.transform import ConfigDecorrelationAugment, pose_from_cer, replace_cer_points
from ved_data.augment.views import EpisodeViews, load_episode_views
from ved_data.export.cloud_stats import per_channel_cloud_stats
from ved_data.export.frame_table import FrameTable, dataset_repo_id, load_frame_table
from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE
from ved_data.geometry.rotations import pose_to_action
from ved_data.native_output import captured_native_output

logger = logging.getLogger(__name__)

PROVENANCE_FILE = "meta/ved_data.json"
RGB_MODES = ("composite", "keep")
# Columns lerobot adds to every frame by itself (never passed to add_frame).
LEROBOT_DEFAULT_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
# Offset of the copy index in the per-variant seed, so copies and epochs never share a stream.
COPY_STREAM_OFFSET = 1_000_003


@dataclass
class MaterializeSummary:
    """What `materialize_augmented` wrote."""

    path: str
    repo_id: str
    source_episodes: int
    variant_episodes: int
    episodes: int
    frames: int
    gave_up: int
    variants: list[dict[str, int]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "variants"}


def materialize_augmented(
    source_root: Path | str,
    output: Path | str,
    copies: int,
    seed: int = 0,
    config: AugmentConfig | None = None,
    repo_id: str | None = None,
    output_repo_id: str | None = None,
    max_variants_per_episode: int | None = None,
    rgb: str = "composite",
    overwrite: bool = False,
) -> MaterializeSummary:
    """Write source episodes plus `copies` augmented variants per recovery-eligible frame (layout above).

    Args:
        source_root: a dataset exported by ved-data.
        output: the new dataset's folder (must not exist unless `overwrite`).
        copies: K, variants per eligible frame.
        seed: base seed; variant (frame t, copy k) draws from `sample_rng(seed, k + offset, index_t)`.
        config: augmentation settings (`p` is ignored: every eligible frame gets K tries).
        max_variants_per_episode: keep at most this many eligible frames per episode (evenly spread).
        rgb: "composite" moves the CER in the canonical view (see `ved_data.augment.render`),
            "keep" leaves the source view (CER still drawn at T_t).
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if copies < 1:
        raise AugmentError(f"--copies must be at least 1, got {copies}")
    if rgb not in RGB_MODES:
        raise AugmentError(f"rgb must be one of {', '.join(RGB_MODES)}, got {rgb!r}")
    source_root, output = Path(source_root), Path(output)
    if output.exists():
        if not overwrite:
            raise AugmentError(f"{output} exists; choose another --output or pass --overwrite")
        shutil.rmtree(output)
    config = config or AugmentConfig()
    provenance = load_provenance(source_root)
    geometry = dataset_geometry(provenance)
    table = load_frame_table(source_root, repo_id)
    meta = table.dataset.meta
    image_keys = list(meta.camera_keys)
    features = {k: v for k, v in meta.features.items() if k not in LEROBOT_DEFAULT_COLUMNS}
    out_repo = output_repo_id or f"{dataset_repo_id(source_root)}_aug{copies}"
    augment = ConfigDecorrelationAugment(geometry, config)
    canonical_key = augment.image_key
    writer = LeRobotDataset.create(repo_id=out_repo, fps=meta.fps, features=features, root=output, use_videos=True)
    summary = MaterializeSummary(str(output.resolve()), out_repo, 0, 0, 0, 0, 0)
    written_episodes = 0
    with per_channel_cloud_stats(), captured_native_output("lerobot augment"):
        try:
            for episode in np.unique(table.episode):
                rows = table.episode_rows(int(episode))
                images = {int(r): _decoded_images(table, int(r), image_keys) for r in rows}
                views = load_episode_views(table, int(episode), geometry, canonical_key) if rgb == "composite" and canonical_key in image_keys else None
                for row in rows:
                    writer.add_frame(_source_frame(table, int(row), features, images[int(row)]))
                writer.save_episode()
                written_episodes += 1
                summary.source_episodes += 1
                summary.frames += len(rows)
                for row in _chosen_eligible(table, rows, max_variants_per_episode):
                    for copy in range(copies):
                        rng = sample_rng(seed, COPY_STREAM_OFFSET + copy, int(table.index[row]))
                        built = _variant_frames(table, rows, int(row), augment, rng, features, images, views, canonical_key)
                        if built is None:
                            summary.gave_up += 1
                            continue
                        frames, recovery_steps = built
                        for frame in frames:
                            writer.add_frame(frame)
                        writer.save_episode()
                        summary.variants.append({
                            "episode_index": written_episodes,
                            "source_episode": int(episode), "source_frame": int(table.frame[row]),
                            "copy": copy, "recovery_steps": recovery_steps, "frames": len(frames),
                        })
                        written_episodes += 1
                        summary.variant_episodes += 1
                        summary.frames += len(frames)
        finally:
            writer.finalize()
    summary.episodes = summary.source_episodes + summary.variant_episodes
    _write_provenance(output, provenance, source_root, copies, seed, config, rgb, max_variants_per_episode, summary)
    logger.info("augment: %d source + %d variant episodes, %d frames (%d variants gave up)",
                summary.source_episodes, summary.variant_episodes, summary.frames, summary.gave_up)
    return summary


def _chosen_eligible(table: FrameTable, rows: np.ndarray, limit: int | None) -> np.ndarray:
    eligible = rows[table.eligible[rows]]
    if limit is None or len(eligible) <= limit:
        return eligible
    return eligible[np.unique(np.linspace(0, len(eligible) - 1, limit).round().astype(int))]


def _decoded_images(table: FrameTable, row: int, image_keys: list[str]) -> dict[str, np.ndarray]:
    if not image_keys:
        return {}
    item = table.decode_frame(row)
    return {key: chw_float_to_hwc_uint8(item[key]) for key in image_keys}


def _cast(features: dict[str, dict], key: str, value: Any) -> np.ndarray:
    spec = features[key]
    return np.asarray(value).astype(spec["dtype"]).reshape(tuple(spec["shape"]))


def _source_frame(table: FrameTable, row: int, features: dict[str, dict], images: dict[str, np.ndarray]) -> dict[str, Any]:
    """add_frame input reproducing one source row (non-video columns from the table, decoded views)."""
    frame: dict[str, Any] = {}
    for key, spec in features.items():
        if spec["dtype"] in ("video", "image"):
            frame[key] = images[key]
        else:
            frame[key] = _cast(features, key, table.columns[key][row])
    frame["task"] = table.dataset.meta.tasks.index[int(table.columns["task_index"][row])]
    return frame


def _variant_frames(
    table: FrameTable,
    episode_rows: np.ndarray,
    row: int,
    augment: ConfigDecorrelationAugment,
    rng: np.random.Generator,
    features: dict[str, dict],
    images: dict[int, dict[str, np.ndarray]],
    views: EpisodeViews | None,
    canonical_key: str,
) -> tuple[list[dict[str, Any]], int] | None:
    """The frames of one variant episode (module docstring) and its recovery length S, or None when every perturbation was rejected."""
    T = pose_from_cer(table.cer_pose[row])
    width = float(table.cer_width[row])
    cloud, labels = table.clouds[row], table.labels[row]
    obstacles = augment.obstacles(cloud[labels == LABEL_SCENE, :3], cloud[labels == LABEL_CER, :3], T, width)
    perturbation = augment.propose(T, width, obstacles, rng)
    if perturbation is None:
        return None
    recovery = perturbation.recovery
    steps = len(recovery)
    poses = np.concatenate([perturbation.T_tilde[None], recovery[:-1]], axis=0)  # r_0 .. r_{S-1}
    targets = pose_to_action(recovery, np.full(steps, width))
    targets[-1] = np.concatenate([table.cer_pose[row], [width]])  # r_S = T_t, the stored values exactly
    base = _source_frame(table, row, features, images[row])
    frames = []
    for k in range(steps):
        cer = perturbation.cer if k == 0 else augment.cer_at(poses[k], width)
        frame = dict(base)
        flat, packed = replace_cer_points(cloud, labels, cer, labels.shape[0], seed=int(table.index[row]))
        frame["point_cloud"] = _cast(features, "point_cloud", flat)
        frame["point_cloud_label"] = _cast(features, "point_cloud_label", packed)
        state = pose_to_action(poses[k], np.asarray(width))
        frame["cer.pose"] = _cast(features, "cer.pose", state[:9])
        frame["cer.width"] = _cast(features, "cer.width", [width])
        if "observation.state" in features:
            frame["observation.state"] = _cast(features, "observation.state", state)
        frame["action"] = _cast(features, "action", targets[k])
        if views is not None:
            frame[canonical_key] = views.composite(row, cer)
        frames.append(frame)
    continuation = episode_rows[np.searchsorted(episode_rows, row):][: max(augment.config.chunk_size - steps, 0)]
    frames += [_source_frame(table, int(r), features, images[int(r)]) for r in continuation]
    return frames, steps


def _write_provenance(
    output: Path, provenance: dict, source_root: Path, copies: int, seed: int, config: AugmentConfig,
    rgb: str, limit: int | None, summary: MaterializeSummary,
) -> None:
    record = dict(provenance)
    record["counts"] = {**provenance.get("counts", {}), "repo_id": summary.repo_id, "episodes": summary.episodes, "frames": summary.frames}
    record["augmentation"] = {
        "source_dataset": str(source_root.resolve()),
        "source_repo_id": provenance.get("counts", {}).get("repo_id"),
        "copies": copies,
        "seed": seed,
        "config": config.model_dump(mode="json"),
        "rgb": rgb,
        "max_variants_per_episode": limit,
        "layout": "each source episode, then its variants; a variant = S recovery frames (CER at T~, r_1..r_{S-1}) "
                  "followed by chunk_size - S unchanged source frames t, t+1, ...",
        "gave_up": summary.gave_up,
        "variants": summary.variants,
    }
    (output / PROVENANCE_FILE).write_text(json.dumps(record, indent=2))
