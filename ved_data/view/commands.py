"""`ved-data view` as plain functions: pick the episode, pick the sink, log, say where it went.

A workspace episode shows every stage's artifact (`workspace_view`); an exported dataset shows
what a policy will be trained on (`dataset_view`). Without a display the recording is saved to a
file (`<workspace>/view/<episode>.rrd` by default) instead of spawning a viewer.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from ved_data.stages.base import RunOptions
from ved_data.view.blueprint import dataset_blueprint, episode_blueprint
from ved_data.view.dataset_view import dataset_name, log_dataset_episode
from ved_data.view.recording import has_display, open_recording
from ved_data.view.resolve import resolve_episode_name
from ved_data.view.workspace_view import log_episode
from ved_data.workspace import WORKSPACE_FILE

logger = logging.getLogger(__name__)

VIEW_DIR = "view"  # inside the workspace: where headless runs put their recordings
DATASET_VIEW_DIR = Path("ved-view")  # relative to the working directory, for datasets outside a workspace
# An exported dataset lives at <workspace>/datasets/<name>/export/<key>/dataset.
DATASET_DEPTH_IN_WORKSPACE = 4


@dataclass(frozen=True)
class ViewResult:
    """What was shown: its name, the frames logged, and the `.rrd` path (None: sent to a viewer)."""

    name: str
    frames: int
    rrd_path: Path | None


def _sink(save: Path | None, spawn: bool | None, default: Path) -> Path | None:
    """The file to write, or None to spawn a viewer (only when asked or a display exists)."""
    if save is not None:
        return Path(save)
    if spawn is None:
        spawn = has_display()
    return None if spawn else default


def view_episode(
    workspace: Path,
    episode: str | int | None = None,
    stages: Sequence[str] | None = None,
    save: Path | None = None,
    spawn: bool | None = None,
    options: RunOptions | None = None,
) -> ViewResult:
    """Record one workspace episode (name or index; default the first) to a file or a viewer."""
    workspace = Path(workspace)
    name = resolve_episode_name(workspace, episode)
    target = _sink(save, spawn, workspace / VIEW_DIR / f"{name}.rrd")
    with open_recording(name, episode_blueprint(), target) as rec:
        data = log_episode(rec, workspace, name, stages, options)
    return ViewResult(name, data.num_frames, target)


def _default_dataset_rrd(dataset: Path, episode_index: int) -> Path:
    resolved = Path(dataset).resolve()
    file_name = f"{dataset_name(dataset)}_episode_{episode_index:03d}.rrd"
    if len(resolved.parents) > DATASET_DEPTH_IN_WORKSPACE:
        workspace = resolved.parents[DATASET_DEPTH_IN_WORKSPACE]
        if (workspace / WORKSPACE_FILE).is_file():
            return workspace / VIEW_DIR / file_name
    return DATASET_VIEW_DIR / file_name


def view_dataset(dataset: Path, episode_index: int = 0, save: Path | None = None, spawn: bool | None = None) -> ViewResult:
    """Record one episode of an exported ved-data LeRobot dataset (never writes into the dataset)."""
    target = _sink(save, spawn, _default_dataset_rrd(dataset, episode_index))
    name = f"{dataset_name(dataset)} episode {episode_index}"
    with open_recording(name, dataset_blueprint(), target) as rec:
        logged = log_dataset_episode(rec, dataset, episode_index)
    return ViewResult(name, logged.frames, target)
