"""`ved-data view`: open a workspace episode (every stage) or an exported dataset in rerun."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from ved_data.workspace import DEFAULT_WORKSPACE

out = Console(soft_wrap=True)


def view(
    episode: Optional[str] = typer.Option(None, "--episode", "-e", help="Episode name or index (default: the first; for --dataset: its episode index)."),
    stage: Optional[list[str]] = typer.Option(None, "--stage", "-s", help="Only these stages (repeatable): ingest, hands, masks, frames, actions, canonical."),
    save: Optional[Path] = typer.Option(None, "--save", help="Write a .rrd file instead of spawning the viewer (the default without a display)."),
    dataset: Optional[str] = typer.Option(None, "--dataset", help="View an exported ved-data LeRobot dataset instead of a workspace episode: "
                                          "the path `canonicalize` printed or its repo id ORG/NAME."),
    workspace: Path = typer.Option(DEFAULT_WORKSPACE, "--workspace", "-w", help="Folder for stage artifacts (cache)."),
) -> None:
    """Look at an episode in rerun: images, landmarks, mask, gripper frame, clouds, CER, actions, phases."""
    from ved_data.api import resolve_dataset
    from ved_data.errors import VedError
    from ved_data.view import view_dataset, view_episode

    if dataset is not None:
        if stage:
            raise VedError("--stage applies to workspace episodes, not to --dataset")
        if episode is not None and not episode.isdigit():
            raise VedError(f"--episode for a dataset is its episode index (0, 1, ...), got {episode!r}")
        result = view_dataset(resolve_dataset(dataset, workspace), int(episode or 0), save=save)
    else:
        result = view_episode(workspace, episode, stage, save=save)
    if result.rrd_path is not None:
        out.print(f"{result.name}: {result.frames} frames → {result.rrd_path}  (open it with: rerun {result.rrd_path})")
    else:
        out.print(f"{result.name}: {result.frames} frames sent to the rerun viewer")


def register(app: typer.Typer) -> None:
    app.command("view")(view)
