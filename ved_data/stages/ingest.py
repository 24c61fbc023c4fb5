"""ingest: validate one raw episode against the capture contract and index its frames.

Every frame's size, bit depth and channels are checked here from its PNG header (the IHDR
chunk, the first 33 bytes), so that later stages can trust sizes and dtypes without this stage
decoding every frame that the hands stage decodes again anyway (JPEG colour: its header, read by
Pillow); a file whose pixel data are corrupt past a valid header fails in the first stage that
decodes it, with the same error naming file and frame. The cache key
includes a fingerprint of the raw files (names, sizes, modification times and the bytes of
`capture.json`), so editing or replacing a raw frame re-runs the pipeline from here.

Ingest also decides which depth frame goes with which colour frame: a capture's own
`depth_frame_offset`, else the offset edge alignment finds (:mod:`ved_data.perception.stream_sync`;
recorders that save colour and depth unsynchronized pair them a frame apart). The frame table
holds the pairs, so every later stage reads them; frames left without a partner are dropped.

A capture with extra cameras (`capture.json` `cameras`) also gets one frame table per camera,
each reference frame paired with that camera's frame nearest in time (`ved_data.multicam`).
"""

from __future__ import annotations

import hashlib
import logging
import struct
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from ved_data import artifacts
from ved_data.capture import RawEpisode
from ved_data.errors import CaptureError
from ved_data.perception.stream_sync import SyncConfig, estimate_depth_offset, paired_rows
from ved_data.recipe import Recipe
from ved_data.stages.base import RunOptions, Stage, StageContext

logger = logging.getLogger(__name__)


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# PNG colour type → channels as OpenCV's IMREAD_UNCHANGED returns them (palette → BGR, grey+alpha → BGRA).
PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 4, 6: 4}


def png_header(path: Path) -> tuple[int, int, int, int] | None:
    """(width, height, bit depth, OpenCV channels) from a PNG's IHDR chunk; None if not a readable PNG."""
    try:
        with open(path, "rb") as stream:
            head = stream.read(33)
    except OSError:
        return None
    if len(head) < 33 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        return None
    width, height, bit_depth, colour_type = struct.unpack(">IIBB", head[16:26])
    if colour_type not in PNG_CHANNELS or width == 0 or height == 0:
        return None
    return width, height, bit_depth, PNG_CHANNELS[colour_type]


def _color_size(path: Path, frame: int) -> tuple[int, int]:
    """(width, height) of a colour frame, checked to be 8-bit (header only for PNG)."""
    if path.suffix.lower() != ".png":  # JPEG: always 8-bit; the size from its header (Pillow reads no pixels)
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(path) as image:
                return image.size
        except (OSError, UnidentifiedImageError):
            raise CaptureError("colour image cannot be read (missing or corrupt file)", path=path, frame=frame) from None
    header = png_header(path)
    if header is None:
        raise CaptureError("colour image cannot be read (missing or corrupt file)", path=path, frame=frame)
    width, height, bit_depth, _ = header
    if bit_depth == 16:
        raise CaptureError("colour image must be 8-bit, got uint16", path=path, frame=frame)
    return width, height


def _depth_size(path: Path, frame: int) -> tuple[int, int]:
    """(width, height) of a depth frame, checked to be single-channel 16-bit from its header."""
    header = png_header(path)
    if header is None:
        raise CaptureError("depth image cannot be read (missing or corrupt file)", path=path, frame=frame)
    width, height, bit_depth, channels = header
    if bit_depth != 16 or channels != 1:
        dtype = "uint16" if bit_depth == 16 else "uint8"
        raise CaptureError(f"depth must be single-channel uint16, got {dtype} with {channels} channel(s)",
                           path=path, frame=frame)
    return width, height


def validate_frame_headers(episode: RawEpisode) -> None:
    """The checks of `ved_data.capture.validate_frames` (size, dtype, readability), from headers."""
    expected = (episode.meta.camera.width, episode.meta.camera.height)
    for index, (color_path, depth_path) in enumerate(zip(episode.color_paths, episode.depth_paths)):
        color = _color_size(color_path, index)
        depth = _depth_size(depth_path, index)
        if color != expected:
            raise CaptureError(f"colour is {color[0]}x{color[1]} but capture.json says {expected[0]}x{expected[1]}",
                               path=color_path, frame=index)
        if depth != color:
            raise CaptureError(f"depth is {depth[0]}x{depth[1]} but colour is {color[0]}x{color[1]}",
                               path=depth_path, frame=index)


def depth_offset(episode: RawEpisode, config: SyncConfig) -> int:
    """The capture's own `depth_frame_offset`, else the one edge alignment finds (logged when not 0)."""
    if episode.meta.depth_frame_offset is not None:
        return episode.meta.depth_frame_offset
    estimate = estimate_depth_offset(episode.num_frames, episode.read_color, episode.read_depth_m, config)
    if estimate.offset:
        scores = ", ".join(f"{k:+d}: {v:.2f}" for k, v in sorted(estimate.chamfer_px.items()))
        logger.warning(
            "%s: depth frame t%+d lines up with colour frame t (mean colour-edge distance of moving depth edges, px: %s; "
            "%d frames with motion); re-paired, %d frame(s) at the end without a partner dropped. Set "
            "depth_frame_offset in capture.json to override.",
            episode.name, estimate.offset, scores, estimate.informative_frames, abs(estimate.offset),
        )
    return estimate.offset


class IngestStage(Stage):
    name = "ingest"
    version = 3  # 2: raw paths stored absolute (#17); 3: colour-depth pairing offset estimated and applied

    def params(self, recipe: Recipe, options: RunOptions) -> dict[str, Any]:
        return {"sync": asdict(SyncConfig())}

    def input_fingerprint(self, episode: RawEpisode | None) -> str:
        assert episode is not None
        digest = hashlib.sha256((episode.folder / "capture.json").read_bytes())
        for path in (*episode.color_paths, *episode.depth_paths):
            stat = path.stat()
            digest.update(f"{path.parent.name}/{path.name}:{stat.st_size}:{stat.st_mtime_ns}".encode())
        for camera in episode.extra_cameras:  # none in a one-camera capture: its key stays what it was
            for path in (*camera.color_paths, *camera.depth_paths):
                stat = path.stat()
                digest.update(f"{camera.name}/{path.parent.name}/{path.name}:{stat.st_size}:{stat.st_mtime_ns}".encode())
        return digest.hexdigest()

    def run(self, ctx: StageContext) -> None:
        episode = ctx.episode
        assert episode is not None
        validate_frame_headers(episode)
        offset = depth_offset(episode, SyncConfig())
        colour_rows, depth_rows = paired_rows(episode.num_frames, offset)
        if colour_rows.size == 0:
            raise CaptureError(f"no frame left after pairing colour with depth at offset {offset}",
                               path=episode.folder / "capture.json")
        artifacts.write_table(
            ctx.output / artifacts.FRAMES_TABLE,
            {
                "frame_index": np.arange(colour_rows.size, dtype=np.int64),
                "timestamp": episode.timestamps[colour_rows].astype(np.float64),
                "color_path": np.asarray([str(episode.color_paths[i]) for i in colour_rows]),
                "depth_path": np.asarray([str(episode.depth_paths[i]) for i in depth_rows]),
            },
        )
        (ctx.output / artifacts.CAPTURE_COPY).write_text(episode.meta.model_dump_json(indent=2))
        if episode.extra_cameras:
            from ved_data.multicam.ingest import validate_camera_headers, write_camera_tables

            validate_camera_headers(episode)
            for name, value in write_camera_tables(episode, colour_rows, ctx.output).items():
                ctx.count(name, value)
        ctx.count("frames", int(colour_rows.size))
        ctx.count("depth_frame_offset", offset)
        logger.debug("ingested %s: %d frames", episode.name, episode.num_frames)
