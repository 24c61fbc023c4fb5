"""Capture readers: one module per recording format, all speaking `base.CaptureReader`.

`FORMATS` lists them in detection order; `detect_format` picks the one a path holds (or says
which candidates it saw), `open_sources` turns a path into one reader per episode. Readers for
formats other than the project's own layout are converted to it (`convert.write_episode`)
before ingest, so every stage downstream reads one layout.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ved_data.errors import CaptureError
from ved_data.readers import azure_kinect, folder, realsense, rise, rosbag
from ved_data.readers.base import CameraSelection, CaptureReader


@dataclass(frozen=True)
class MultiCameraReading:
    """How a format reads a recording with several cameras as one multi-camera episode (`--fuse-cameras`)."""

    sources: Callable[[Path], list[Path]]  # one path per multi-camera episode
    episode_name: Callable[[Path], str]
    open: Callable[[Path, str | None], CaptureReader]  # (source, reference camera or None)


@dataclass(frozen=True)
class ReaderFormat:
    name: str
    detect: Callable[[Path], bool]  # does this path hold recordings of the format?
    sources: Callable[[Path], list[Path]]  # one path per episode
    open: Callable[..., CaptureReader]
    takes_topics: bool = False
    episode_name: Callable[[Path], str] = lambda source: source.stem if source.is_file() else source.name
    multi_camera: MultiCameraReading | None = None  # formats that can fuse a recording's cameras into one episode


FORMATS: dict[str, ReaderFormat] = {
    f.name: f
    for f in (
        ReaderFormat(folder.FORMAT, folder.detect, folder.sources, folder.open_reader,
                     multi_camera=MultiCameraReading(folder.sources, lambda source: Path(source).name, folder.open_multi_camera)),
        ReaderFormat(realsense.FORMAT, realsense.detect, realsense.sources, realsense.open_reader),
        ReaderFormat(azure_kinect.FORMAT, azure_kinect.detect, azure_kinect.sources, azure_kinect.open_reader),
        ReaderFormat(rise.FORMAT, rise.detect, rise.sources, rise.open_reader, episode_name=rise.episode_name,
                     multi_camera=MultiCameraReading(rise.episode_sources, rise.multi_camera_episode_name,
                                                     rise.RiseMultiCameraReader)),
        ReaderFormat(rosbag.FORMAT_ROS2, rosbag.detect_ros2, rosbag.sources_ros2, rosbag.RosBagReader, takes_topics=True),
        ReaderFormat(rosbag.FORMAT_ROS1, rosbag.detect_ros1, rosbag.sources_ros1, rosbag.RosBagReader, takes_topics=True),
    )
}


def detect_format(path: Path) -> str:
    """The one format `path` holds; a `CaptureError` naming the candidates when none or several match."""
    path = Path(path)
    if not path.exists():
        raise CaptureError("input does not exist", path=path)
    found = [name for name, fmt in FORMATS.items() if fmt.detect(path)]
    if not found:
        raise CaptureError(f"no readable recordings found (formats: {', '.join(FORMATS)}); "
                           "see the README's input section", path=path)
    if len(found) > 1:
        raise CaptureError(f"holds recordings of several formats ({', '.join(found)}): choose one with --format", path=path)
    return found[0]


def resolve_format(path: Path, fmt: str | None) -> ReaderFormat:
    if fmt is None:
        return FORMATS[detect_format(path)]
    if fmt not in FORMATS:
        raise CaptureError(f"unknown format {fmt!r} (known: {', '.join(FORMATS)})", path=path)
    return FORMATS[fmt]


def open_reader(source: Path, fmt: ReaderFormat, topics: dict[str, str] | None = None,
                cameras: CameraSelection | None = None) -> CaptureReader:
    if cameras is not None and cameras.fuse:
        if fmt.multi_camera is None:
            raise CaptureError(f"{fmt.name} recordings hold one camera each: cameras cannot be fused", path=source)
        return fmt.multi_camera.open(source, cameras.reference)
    return fmt.open(source, topics) if fmt.takes_topics else fmt.open(source)
