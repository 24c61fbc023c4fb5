"""The input options `ingest` and `convert` share: which reader (`--format`), which ROS topics (`--topic`),
and whether a multi-camera recording becomes one episode (`--fuse-cameras`, `--reference-camera`)."""

from __future__ import annotations

from typing import Optional

import typer

FormatOpt = typer.Option(None, "--format", "-f",
                         help="Input format (default: detected): folder, azure-kinect, ros2, ros1, realsense, rise.")
TopicOpt = typer.Option(None, "--topic", help="ROS bags: KIND=TOPIC, KIND one of color, depth, info (repeatable; default: detected).")


def parse_topics(values: Optional[list[str]]) -> dict[str, str] | None:
    """`--topic color=/cam/image` options → {"color": "/cam/image"}."""
    if not values:
        return None
    topics = {}
    for value in values:
        kind, sep, topic = value.partition("=")
        if not sep or not topic:
            raise typer.BadParameter(f"expected KIND=TOPIC, got {value!r}", param_hint="--topic")
        topics[kind.strip()] = topic.strip()
    return topics


FuseCamerasOpt = typer.Option(False, "--fuse-cameras",
                              help="RISE: read a multi-camera episode as ONE episode with extra cameras (fused into the "
                                   "reference camera's canonical cloud) instead of one episode per camera.")
ReferenceCameraOpt = typer.Option(None, "--reference-camera",
                                  help="With several cameras fused: the serial of the reference camera (clouds, actions "
                                       "and CER in its frame; default: the first in sorted order). Implies --fuse-cameras.")


def camera_selection(fuse: bool, reference: Optional[str]):
    """The readers' `CameraSelection`, or None for the default (each camera its own episode)."""
    from ved_data.readers.base import CameraSelection

    return CameraSelection(fuse=True, reference=reference) if fuse or reference else None
