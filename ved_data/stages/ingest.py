"""ingest: validate one raw episode against the capture contract and index its frames.

Every frame is decoded once here, so that later stages can trust sizes and dtypes. The cache key
includes a fingerprint of the raw files (names, sizes, modification times and the bytes of
`capture.json`), so editing or replacing a raw frame re-runs the pipeline from here.
"""

from __future__ import annotations

import hashlib
import logging

import numpy as np

from ved_data import artifacts
from ved_data.capture import RawEpisode, validate_frames
from ved_data.stages.base import Stage, StageContext

logger = logging.getLogger(__name__)


class IngestStage(Stage):
    name = "ingest"
    version = 1

    def input_fingerprint(self, episode: RawEpisode | None) -> str:
        assert episode is not None
        digest = hashlib.sha256((episode.folder / "capture.json").read_bytes())
        for path in (*episode.color_paths, *episode.depth_paths):
            stat = path.stat()
            digest.update(f"{path.parent.name}/{path.name}:{stat.st_size}:{stat.st_mtime_ns}".encode())
        return digest.hexdigest()

    def run(self, ctx: StageContext) -> None:
        episode = ctx.episode
        assert episode is not None
        validate_frames(episode)
        artifacts.write_table(
            ctx.output / artifacts.FRAMES_TABLE,
            {
                "frame_index": np.arange(episode.num_frames, dtype=np.int64),
                "timestamp": episode.timestamps.astype(np.float64),
                "color_path": np.asarray([str(p) for p in episode.color_paths]),
                "depth_path": np.asarray([str(p) for p in episode.depth_paths]),
            },
        )
        (ctx.output / artifacts.CAPTURE_COPY).write_text(episode.meta.model_dump_json(indent=2))
        ctx.count("frames", episode.num_frames)
        logger.debug("ingested %s: %d frames", episode.name, episode.num_frames)
