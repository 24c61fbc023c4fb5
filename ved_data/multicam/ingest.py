"""Ingest's part for extra cameras: their frames checked from headers, then paired with the reference's."""

from __future__ import annotations

from ved_data.capture import RawEpisode
from ved_data.errors import CaptureError
from ved_data.multicam.frames import write_camera_tables

__all__ = ["validate_camera_headers", "write_camera_tables"]


def validate_camera_headers(episode: RawEpisode) -> None:
    """Size, bit depth and channels of every extra camera's frames, from their headers (as ingest checks its own)."""
    from ved_data.stages.ingest import _color_size, _depth_size

    for camera in episode.extra_cameras:
        expected = (camera.meta.camera.width, camera.meta.camera.height)
        for index, (color_path, depth_path) in enumerate(zip(camera.color_paths, camera.depth_paths)):
            color, depth = _color_size(color_path, index), _depth_size(depth_path, index)
            if color != expected:
                raise CaptureError(f"colour is {color[0]}x{color[1]} but capture.json says {expected[0]}x{expected[1]} "
                                   f"for camera {camera.name}", path=color_path, frame=index)
            if depth != color:
                raise CaptureError(f"depth is {depth[0]}x{depth[1]} but colour is {color[0]}x{color[1]}",
                                   path=depth_path, frame=index)
