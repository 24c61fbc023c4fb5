"""`ved-data bench real`: embodiment masks against outlines drawn by eye on real RGB-D frames.

Each labelled dataset (``tests/data/real_labels/<dataset>/``, see
:mod:`ved_data.perception.real_labels`) becomes one raw episode of its labelled frames in time
order, which runs through the real ingest -> hands -> masks stages. Definitions:

- ``arm_coverage``: share of a frame's labelled arm pixels (hand, forearm, sleeve; ``ignore``
  left out) inside the masks stage's final (dilated) mask, over frames with a labelled arm.
- ``object_masked``: share of the labelled held object's pixels inside that mask, over frames
  where an object is held. Removing the object is the worse failure: its points are task geometry.
- ``flag_<name>_fraction``: share of frames each hands/masks flag fires on (``mask_untrusted``:
  the mask disagreed with its neighbours and was repaired or left out of the background).
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ved_data import artifacts
from ved_data.bench.synthetic import percentile_figures, run_stages
from ved_data.perception.landmarks import FrameFlag
from ved_data.perception.real_labels import LabelledSequence, load_labelled_sequences
from ved_data.workspace import read_manifest

#: Where the repository keeps its labelled real frames (a source checkout; `--labels` elsewhere).
DEFAULT_LABELS = Path(__file__).resolve().parents[2] / "tests" / "data" / "real_labels"
STAGES = ("ingest", "hands", "masks")


def source_frames(sequence: LabelledSequence) -> list[tuple[Path, Path]]:
    """(colour, depth) of every frame of the recording the labels were drawn on, in time order.

    The whole sequence runs, not only its labelled frames: stages that look at neighbouring frames
    (the colour–depth pairing, mask consistency) see what a user's run sees.
    """
    first = sequence.frames[0]
    colours = sorted(first.image.parent.glob(f"*{first.image.suffix}"))
    return [(colour, first.depth.parent / f"{colour.stem}{first.depth.suffix}") for colour in colours]


def write_raw_episode(sequence: LabelledSequence, folder: Path) -> Path:
    """The labelled recording as a raw episode in our folder layout (copies, never moves)."""
    (folder / "color").mkdir(parents=True)
    (folder / "depth").mkdir(parents=True)
    frames = source_frames(sequence)
    first = float(frames[0][0].stem)
    unit = float(sequence.camera.get("seconds_per_name_unit", 1.0 / sequence.camera["fps"]))
    timestamps = []
    for number, (colour, depth) in enumerate(frames):
        shutil.copyfile(colour, folder / "color" / f"{number:06d}{colour.suffix}")
        shutil.copyfile(depth, folder / "depth" / f"{number:06d}.png")
        timestamps.append((float(colour.stem) - first) * unit)
    meta = {"schema_version": 1, "camera": sequence.camera["camera"], "depth_scale": sequence.camera["depth_scale"],
            "depth_registered_to_color": True, "fps": sequence.camera["fps"], "timestamps": timestamps}
    (folder / "capture.json").write_text(json.dumps(meta, indent=1))
    return folder


def labelled_rows(sequence: LabelledSequence, ingest_frames: dict[str, np.ndarray]) -> list[int | None]:
    """Each labelled frame's row in the ingested episode (None: dropped, e.g. left without a depth partner)."""
    names = [colour.stem for colour, _ in source_frames(sequence)]
    row_of_raw = {int(Path(path).stem): row for row, path in enumerate(ingest_frames["color_path"])}
    return [row_of_raw.get(names.index(frame.name)) for frame in sequence.frames]


def _stage_folder(report, episode: str, stage: str) -> Path:
    for episode_report in report.episodes:
        if episode_report.episode == episode and episode_report.artifact(stage) is not None:
            return Path(episode_report.artifact(stage)[0])
    raise RuntimeError(f"bench real: {episode} has no {stage} artifact in the run report")


def _spread(prefix: str, values: list[float]) -> dict[str, float]:
    """Median, p10 and p90 of per-frame shares (p10 is the bad end of coverage, p90 of object loss)."""
    return {**percentile_figures(prefix, values, 10), **percentile_figures(prefix, values, 90)}


def score_sequence(sequence: LabelledSequence, masks: np.ndarray, rows: list[int | None]) -> tuple[list[float], list[float]]:
    """Per-frame arm coverage (frames with an arm) and object-masked share (frames holding one)."""
    coverage, object_masked = [], []
    for frame, row in zip(sequence.frames, rows, strict=True):
        if row is None:
            continue
        mask = masks[row]
        if frame.arm.any():
            coverage.append(float(mask[frame.arm].mean()))
        if frame.held and frame.held_object.any():
            object_masked.append(float(mask[frame.held_object].mean()))
    return coverage, object_masked


def bench_real(labels_root: Path = DEFAULT_LABELS, data_root: Path | None = None,
               workdir: Path | None = None) -> dict[str, Any]:
    """Run the mask stages on every labelled dataset and score them (see the module docstring)."""
    sequences = load_labelled_sequences(labels_root, data_root)
    figures: dict[str, Any] = {}
    all_coverage: list[float] = []
    all_object: list[float] = []
    flag_counts: dict[str, int] = {}
    total_frames = 0
    unpaired = 0
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        root = Path(tmp)
        folders = [write_raw_episode(s, root / "raw" / s.name) for s in sequences]
        report = run_stages(folders, root / "ws", STAGES)
        failed = [(e.episode, e.failed.stage, e.failed.reason) for e in report.episodes if e.failed]
        if failed:
            raise RuntimeError(f"bench real: episodes failed: {failed}")
        for sequence in sequences:
            masks_dir = _stage_folder(report, sequence.name, "masks")
            hands_dir = _stage_folder(report, sequence.name, "hands")
            masks = artifacts.load_masks(masks_dir / artifacts.MASKS_FILE)
            ingest_dir = _stage_folder(report, sequence.name, "ingest")
            rows = labelled_rows(sequence, artifacts.load_table(ingest_dir / artifacts.FRAMES_TABLE))
            coverage, object_masked = score_sequence(sequence, masks, rows)
            unpaired += sum(row is None for row in rows)
            ingest_counts = (read_manifest(ingest_dir) or {}).get("counters", {})
            figures[f"{sequence.name}_depth_frame_offset"] = int(ingest_counts.get("depth_frame_offset", 0))
            all_coverage += coverage
            all_object += object_masked
            figures.update({f"{sequence.name}_{k}": v for k, v in _spread("arm_coverage", coverage).items()})
            figures.update({f"{sequence.name}_{k}": v for k, v in _spread("object_masked", object_masked).items()})
            hands = artifacts.load_table(hands_dir / artifacts.LANDMARKS_TABLE)
            flags = np.asarray(hands["flag"], dtype=np.int64)
            for flag in FrameFlag:
                if flag.value:
                    flag_counts[flag.name.lower()] = flag_counts.get(flag.name.lower(), 0) + int(((flags & flag.value) > 0).sum())
            mask_frames = masks_dir / artifacts.MASK_FRAMES_TABLE
            if mask_frames.is_file():
                trusted = artifacts.load_table(mask_frames)["mask_trusted"]
                flag_counts["mask_untrusted"] = flag_counts.get("mask_untrusted", 0) + int((~trusted).sum())
            total_frames += masks.shape[0]
            manifest = read_manifest(masks_dir) or {}
            figures[f"{sequence.name}_masks_ms_per_frame"] = 1000.0 * float(manifest.get("seconds", 0.0)) / len(sequence.frames)
    figures.update(_spread("arm_coverage", all_coverage))
    figures.update(_spread("object_masked", all_object))
    figures.update({f"flag_{name}_fraction": count / max(1, total_frames) for name, count in sorted(flag_counts.items())})
    figures.update({"labelled_frames": sum(len(s.frames) for s in sequences), "frames_run": total_frames,
                    "labelled_frames_unpaired": unpaired, "frames_with_arm": len(all_coverage),
                    "frames_holding_object": len(all_object), "datasets": [s.name for s in sequences]})
    return figures
