"""The project's own raw layout (`capture.json` + `color/` + `depth/`) as a reader.

Ingest reads this layout directly (`ved_data.capture`); the reader exists so that `convert`
and the round-trip tests treat it like any other format.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

from ved_data.capture import (CAPTURE_FILE, ExtraCameraFrames, RawEpisode, discover_episodes, open_episode, read_color,
                              read_depth_raw)
from ved_data.readers.base import ExtraStream, Frame, StreamCalibration

FORMAT = "folder"


def detect(path: Path) -> bool:
    path = Path(path)
    return path.is_dir() and ((path / CAPTURE_FILE).is_file() or any((p / CAPTURE_FILE).is_file() for p in path.iterdir() if p.is_dir()))


def sources(path: Path) -> list[Path]:
    return discover_episodes(path)


class FolderReader:
    def __init__(self, source: Path):
        self.source = Path(source)
        self.episode: RawEpisode = open_episode(self.source)
        self.name = self.episode.name

    def calibration(self) -> StreamCalibration:
        meta = self.episode.meta
        extra = {k: v for k, v in meta.model_dump().items()
                 if k not in ("schema_version", "camera", "depth_scale", "depth_registered_to_color", "fps", "timestamps",
                              "cameras")}
        return StreamCalibration(meta.camera, meta.depth_scale, meta.fps, extra)

    def extra_cameras(self) -> list[ExtraStream]:
        """The episode's extra cameras (`capture.json` `cameras`), frames streamed from `cameras/<name>/`."""
        streams = []
        for camera in self.episode.extra_cameras:
            extra = {k: v for k, v in camera.meta.model_dump().items()
                     if k not in ("name", "camera", "depth_scale", "T_ref_camera", "timestamps")}
            calibration = StreamCalibration(camera.meta.camera, camera.meta.depth_scale, self.episode.meta.fps, extra)
            streams.append(ExtraStream(camera.name, calibration, camera.meta.T_ref_camera, _frame_stream(camera)))
        return streams

    def frames(self) -> Iterator[Frame]:
        stamps = self.episode.timestamps
        for index in range(self.episode.num_frames):
            color_path = self.episode.color_paths[index]
            jpeg = color_path.read_bytes() if color_path.suffix.lower() in (".jpg", ".jpeg") else None
            yield Frame(
                timestamp=float(stamps[index]),
                depth=read_depth_raw(self.episode.depth_paths[index], index),
                color=None if jpeg is not None else self.episode.read_color(index),
                color_jpeg=jpeg,
            )


def _frame_stream(camera: ExtraCameraFrames):
    def frames() -> Iterator[Frame]:
        stamps = camera.timestamps
        for index, (color_path, depth_path) in enumerate(zip(camera.color_paths, camera.depth_paths)):
            jpeg = color_path.read_bytes() if color_path.suffix.lower() in (".jpg", ".jpeg") else None
            yield Frame(timestamp=float(stamps[index]), depth=read_depth_raw(depth_path, index),
                        color=None if jpeg is not None else read_color(color_path, index), color_jpeg=jpeg)

    return frames


open_reader = FolderReader


def open_multi_camera(source: Path, reference: str | None = None) -> FolderReader:
    """The folder layout's episodes already hold their extra cameras; its reference camera is the top-level one."""
    reader = FolderReader(source)
    current = reader.episode.meta.camera_name
    if reference is not None and reference != current:
        from ved_data.errors import CaptureError

        raise CaptureError(f"the reference camera of this layout is its top-level camera ({current or 'unnamed'}); "
                           f"re-choosing it ({reference}) is not supported", path=source)
    return reader
