"""Decoded canonical views of one episode, ready for CER-moving composites.

Why: moving the CER in the RGB view without a CER-free background view needs the episode's
other frames (see `ved_data.augment.render`). This decodes an episode's views once, computes each
frame's CER footprint and the CER-free median background, and then composites any frame with a
CER at any pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ved_data.augment.config import DatasetGeometry
from ved_data.augment.render import chw_float_to_hwc_uint8, cer_footprint, episode_cer_free_background, replace_cer_in_view
from ved_data.augment.transform import pose_from_cer
from ved_data.cer import cer_points
from ved_data.errors import VedError
from ved_data.export.frame_table import FrameTable


@dataclass
class EpisodeViews:
    """`views` (T, H, W, 3) uint8 of `rows` (T,), their CER `footprints` (T, H, W), the CER-free `background`, `seen`."""

    rows: np.ndarray
    views: np.ndarray
    footprints: np.ndarray
    background: np.ndarray
    seen: np.ndarray
    geometry: DatasetGeometry

    def view(self, row: int) -> np.ndarray:
        """(H, W, 3) uint8 canonical view of a table row of this episode."""
        return self.views[self._position(row)]

    def composite(self, row: int, new_cer_cam: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8: the view of `row` with its CER replaced by `new_cer_cam` (K, 3)."""
        k = self._position(row)
        return replace_cer_in_view(self.views[k], self.footprints[k], new_cer_cam, self.background, self.seen, self.geometry.intrinsics, self.geometry.voxel_size)

    def _position(self, row: int) -> int:
        hits = np.flatnonzero(self.rows == row)
        if len(hits) == 0:
            raise VedError(f"row {row} is not in this episode's views")
        return int(hits[0])


def frame_cer(table: FrameTable, row: int, geometry: DatasetGeometry) -> np.ndarray:
    """(K, 3) CER of a table row at its own stored pose and width."""
    return cer_points(pose_from_cer(table.cer_pose[row]), float(table.cer_width[row]), geometry.design, geometry.gripper, geometry.voxel_size)


def load_episode_views(table: FrameTable, episode: int, geometry: DatasetGeometry, image_key: str) -> EpisodeViews:
    """Decode one episode's `image_key` views and build its CER-free background."""
    if geometry.intrinsics is None:
        raise VedError("the dataset's provenance has no camera intrinsics; the RGB view cannot be composited")
    rows = table.episode_rows(episode)
    views = np.stack([chw_float_to_hwc_uint8(table.decode_frame(int(r))[image_key]) for r in rows])
    footprints = np.stack([cer_footprint(frame_cer(table, int(r), geometry), geometry.intrinsics, geometry.voxel_size) for r in rows])
    background, seen = episode_cer_free_background(views, footprints)
    return EpisodeViews(rows, views, footprints, background, seen, geometry)
