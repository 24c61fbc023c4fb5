"""Every non-video column of an exported ved-data dataset as numpy arrays, in one read.

Why: the offline augmentation, the cue-conflict diagnostic and the reference policies need the
clouds, CER poses, actions and phases of many frames at once, and random access through
`LeRobotDataset.__getitem__` would decode a video frame per row. The parquet columns come back
through lerobot's own `hf_dataset` (a few milliseconds for a whole dataset); video frames are
decoded only on request (`decode_frame`).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ved_data.errors import VedError
from ved_data.export.lerobot_features import POINT_CHANNELS

logger = logging.getLogger(__name__)

INFO_FILE = "meta/info.json"
PROVENANCE_FILE = "meta/ved_data.json"
REQUIRED_COLUMNS = ("point_cloud", "point_cloud_label", "cer.pose", "cer.width", "action", "phase", "recovery_eligible")


class DatasetFormatError(VedError, ValueError):
    """A dataset lacks what ved-data's tools need (not a LeRobot dataset, or not exported by ved-data)."""


def dataset_repo_id(dataset_root: Path | str) -> str:
    """The repo id recorded in the dataset's provenance, else `local/<folder name>`."""
    root = Path(dataset_root)
    if not (root / INFO_FILE).is_file():
        raise DatasetFormatError(f"{root}: not a LeRobot dataset (no {INFO_FILE})")
    provenance = root / PROVENANCE_FILE
    if provenance.is_file():
        repo_id = json.loads(provenance.read_text()).get("counts", {}).get("repo_id")
        if repo_id:
            return str(repo_id)
    return f"local/{root.name}"


@dataclass
class FrameTable:
    """Per-frame columns of a ved-data dataset (F frames, N points per cloud).

    `clouds` (F, N, 6) float32, `labels` (F, N) uint8, `cer_pose` (F, 9), `cer_width` (F,),
    `actions` (F, 10), `phase` (F,) int, `eligible` (F,) bool, `episode` (F,) int, `frame` (F,) int,
    `index` (F,) int (the global index), `columns` every column as loaded.
    """

    dataset: Any
    clouds: np.ndarray
    labels: np.ndarray
    cer_pose: np.ndarray
    cer_width: np.ndarray
    actions: np.ndarray
    phase: np.ndarray
    eligible: np.ndarray
    episode: np.ndarray
    frame: np.ndarray
    index: np.ndarray
    columns: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.index)

    @property
    def states(self) -> np.ndarray:
        """(F, 10) CER pose + width: the current state s of each frame."""
        return np.concatenate([self.cer_pose, self.cer_width[:, None]], axis=1)

    def episode_rows(self, episode: int) -> np.ndarray:
        """Row numbers of one episode, in frame order."""
        rows = np.flatnonzero(self.episode == episode)
        return rows[np.argsort(self.frame[rows], kind="stable")]

    def is_last_of_episode(self) -> np.ndarray:
        """(F,) bool: frames without a next frame (their action is a hold at their own pose)."""
        last = np.zeros(len(self), dtype=bool)
        for episode in np.unique(self.episode):
            last[self.episode_rows(int(episode))[-1]] = True
        return last

    def decode_frame(self, row: int) -> dict[str, Any]:
        """The full LeRobot item of one row (decodes its video frames)."""
        return self.dataset[int(row)]


def load_frame_table(dataset_root: Path | str, repo_id: str | None = None) -> FrameTable:
    """Open the dataset (no action chunk) and read every non-video column into a `FrameTable`."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(dataset_root)
    dataset = LeRobotDataset(repo_id or dataset_repo_id(root), root=root)
    columns = dataset.hf_dataset.with_format("numpy")[:]
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing:
        raise DatasetFormatError(f"{root}: not a ved-data dataset, missing columns {', '.join(missing)}")
    frames = len(columns["index"])
    clouds = np.asarray(columns["point_cloud"], dtype=np.float32).reshape(frames, -1, POINT_CHANNELS)
    return FrameTable(
        dataset=dataset,
        clouds=clouds,
        labels=np.asarray(columns["point_cloud_label"]).astype(np.uint8).reshape(frames, -1),
        cer_pose=np.asarray(columns["cer.pose"], dtype=np.float32).reshape(frames, 9),
        cer_width=np.asarray(columns["cer.width"], dtype=np.float32).reshape(frames),
        actions=np.asarray(columns["action"], dtype=np.float32).reshape(frames, 10),
        phase=np.asarray(columns["phase"]).astype(np.int64).reshape(frames),
        eligible=np.asarray(columns["recovery_eligible"]).astype(bool).reshape(frames),
        episode=np.asarray(columns["episode_index"]).astype(np.int64).reshape(frames),
        frame=np.asarray(columns["frame_index"]).astype(np.int64).reshape(frames),
        index=np.asarray(columns["index"]).astype(np.int64).reshape(frames),
        columns=columns,
    )
