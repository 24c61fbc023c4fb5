"""`ved-data convert SRC DST`: write any readable recording(s) as the project's own raw layout."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from ved_data_cli.input_options import (FormatOpt, FuseCamerasOpt, ReferenceCameraOpt, TopicOpt, camera_selection,
                                        parse_topics)

out = Console(soft_wrap=True)
console = Console(stderr=True, soft_wrap=True)


def convert(
    source: Path = typer.Argument(..., help="A recording (.mkv, ROS bag, ...) or a folder of them."),
    destination: Path = typer.Argument(..., help="Raw root to write: one episode folder per recording."),
    fmt: Optional[str] = FormatOpt,
    topics: Optional[list[str]] = TopicOpt,
    fuse_cameras: bool = FuseCamerasOpt,
    reference_camera: Optional[str] = ReferenceCameraOpt,
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="Recordings converted in parallel processes."),
) -> None:
    """Convert recordings to `capture.json` + `color/` + `depth/` episodes (re-running skips unchanged ones)."""
    from ved_data.errors import VedError
    from ved_data.readers.convert import SOURCE_STAMP, convert_input

    if destination.exists() and any(not (p.is_dir() and (p / SOURCE_STAMP).is_file()) for p in destination.iterdir()):
        raise VedError(f"{destination}: holds files `ved-data convert` did not write; choose a new or empty folder")
    report = convert_input(source, destination, fmt, parse_topics(topics), jobs=jobs,
                           cameras=camera_selection(fuse_cameras, reference_camera))
    for name, reason in report.failures:
        console.print(f"  [red]{name}[/red]: {reason}", highlight=False)
    total = len(report.folders) + len(report.failures)
    out.print(f"converted {len(report.converted)}, unchanged {len(report.current)}, failed {len(report.failures)} "
              f"of {total} recording(s) into {destination}")
    raise typer.Exit(0 if not report.failures else (1 if not report.folders else 3))


def register(app: typer.Typer) -> None:
    app.command("convert")(convert)
