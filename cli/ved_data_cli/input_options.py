"""The input options `ingest` and `convert` share: which reader (`--format`) and which ROS topics (`--topic`)."""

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
