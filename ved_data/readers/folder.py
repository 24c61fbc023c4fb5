"""The project's own raw layout (`capture.json` + `color/` + `depth/`) as a reader.

Ingest reads this layout directly (`ved_data.capture`); the reader exists so that `convert`
and the round-trip tests treat it like any other format.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

from ved_data.capture import CAPTURE_FILE, RawEpisode, discover_episodes, open_episode, read_depth_raw
from ved_data.readers.base import Frame, StreamCalibration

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
                 if k not in ("schema_version", "camera", "depth_scale", "depth_registered_to_color", "fps", "timestamps")}
        return StreamCalibration(meta.camera, meta.depth_scale, meta.fps, extra)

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


open_reader = FolderReader
