"""Colour–depth stream pairing: find the frame offset at which depth images line up with colour.

Why: recorders that save the colour and depth topics separately (ROS ``image_raw`` +
``depth_registered`` without a synchronizer, as on the Fetch head camera) can pair colour frame
``t`` with the depth captured a frame earlier or later. On a static scene nothing shows; on the
moving arm the depth silhouette sits a frame's motion away from the colour one, so a mask drawn
from depth misses the arm in colour and cuts into the held object, and the arm's depth points
stay in the cloud. Everything downstream reads the pairing from ingest's frame table, so fixing it
there fixes every stage at once.

How: registered depth edges (jumps in depth) are also colour edges (object boundaries), and only
the pairing in time can make the *moving* ones coincide. For a few sampled frames, the depth edges
that move between neighbouring depth frames are scored by their mean distance to the nearest
colour edge (a chamfer distance, from OpenCV's distance transform), for every candidate offset.
An offset other than 0 is taken only when it clearly beats 0 on frames with motion
(:class:`SyncConfig`); static episodes and correctly paired ones keep 0.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from ved_data.prefetch import frame_threads, prefetched

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SyncConfig:
    max_offset: int = 2
    """Largest colour–depth offset tried, in frames (both directions)."""
    samples: int = 24
    """Frames sampled evenly over the episode; each costs one colour and 2·max_offset+1 depth decodes."""
    work_width: int = 640
    """Frames are compared at this width at most (edges need no more detail)."""
    depth_jump_m: float = 0.04
    """A depth edge: a jump of at least this much between neighbouring pixels."""
    motion_m: float = 0.10
    """A depth edge moves when the depth there changes by this much across the candidate frames."""
    min_moving_edges: int = 40
    """A sampled frame informs the choice only with at least this many moving depth-edge pixels."""
    clip_px: float = 12.0
    """Edge distances are clipped here so that a few edges without a colour partner cannot dominate."""
    min_informative_frames: int = 3
    """Fewer informative frames than this: keep offset 0 (no evidence)."""
    min_gain: float = 0.25
    """An offset k != 0 is taken only if its mean chamfer is this fraction below offset 0's."""
    canny_low: int = 40
    canny_high: int = 120


@dataclass(frozen=True)
class SyncEstimate:
    offset: int
    """Depth frame ``t + offset`` pairs with colour frame ``t``."""
    chamfer_px: dict[int, float] = field(default_factory=dict)
    """Mean edge distance per candidate offset over the informative frames (empty if none)."""
    informative_frames: int = 0


def _resize(image: np.ndarray, width: int, interpolation: int) -> np.ndarray:
    if image.shape[1] <= width:
        return image
    scale = width / image.shape[1]
    return cv2.resize(image, (width, round(image.shape[0] * scale)), interpolation=interpolation)


def depth_edges(depth_m: np.ndarray, jump_m: float) -> np.ndarray:
    """Pixels next to a depth jump of at least ``jump_m`` between valid neighbours."""
    valid = depth_m > 0
    gx = np.abs(np.diff(depth_m, axis=1, append=depth_m[:, -1:]))
    gy = np.abs(np.diff(depth_m, axis=0, append=depth_m[-1:, :]))
    both_x = valid & np.roll(valid, -1, axis=1)
    both_y = valid & np.roll(valid, -1, axis=0)
    return ((gx >= jump_m) & both_x) | ((gy >= jump_m) & both_y)


def colour_edge_distance(color_rgb: np.ndarray, config: SyncConfig) -> np.ndarray:
    """Distance (px) from every pixel to the nearest Canny edge of the (RGB) colour frame."""
    grey = cv2.cvtColor(color_rgb, cv2.COLOR_RGB2GRAY) if color_rgb.ndim == 3 else color_rgb
    edges = cv2.Canny(grey, config.canny_low, config.canny_high)
    return cv2.distanceTransform((edges == 0).astype(np.uint8), cv2.DIST_L2, 3)


def frame_scores(color_rgb: np.ndarray, depths_m: dict[int, np.ndarray], config: SyncConfig) -> dict[int, float] | None:
    """Mean clipped colour-edge distance of each candidate depth frame's moving edges; None if static."""
    distance = colour_edge_distance(color_rgb, config)
    stack = np.stack(list(depths_m.values()))
    valid = (stack > 0).all(axis=0)
    moving = valid & (stack.max(axis=0) - stack.min(axis=0) >= config.motion_m)
    # Opening first: sensor flicker on static edges changes single pixels, a moving body whole patches.
    moving = cv2.morphologyEx(moving.astype(np.uint8), cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
    moving = cv2.dilate(moving, np.ones((7, 7), np.uint8)) > 0
    scores = {}
    for offset, depth in depths_m.items():
        edges = depth_edges(depth, config.depth_jump_m) & moving
        if int(edges.sum()) < config.min_moving_edges:
            return None
        scores[offset] = float(np.minimum(distance[edges], config.clip_px).mean())
    return scores


def estimate_depth_offset(
    num_frames: int,
    read_color: Callable[[int], np.ndarray],
    read_depth_m: Callable[[int], np.ndarray],
    config: SyncConfig = SyncConfig(),
) -> SyncEstimate:
    """The colour–depth pairing offset of one episode (see the module docstring)."""
    k = config.max_offset
    if num_frames < 2 * k + 2:
        return SyncEstimate(offset=0)
    centres = np.unique(np.linspace(k, num_frames - 1 - k, min(config.samples, num_frames - 2 * k)).round().astype(int))
    threads = frame_threads()

    # Neighbouring centres (a short episode) share depth frames: each is decoded once while in reach.
    @functools.lru_cache(maxsize=(2 * k + 1) * (2 * threads + 1))
    def depth(index: int) -> np.ndarray:
        return _resize(read_depth_m(index).astype(np.float32), config.work_width, cv2.INTER_NEAREST)

    def centre_scores(centre: int) -> dict[int, float] | None:
        """One sampled frame's scores, decoded and scored on a worker thread."""
        color = _resize(read_color(int(centre)), config.work_width, cv2.INTER_AREA)
        return frame_scores(color, {o: depth(int(centre) + o) for o in range(-k, k + 1)}, config)

    per_frame = [scores for scores in prefetched(centre_scores, centres.tolist(), ahead=2 * threads, workers=threads)
                 if scores is not None]
    if len(per_frame) < config.min_informative_frames:
        return SyncEstimate(offset=0, informative_frames=len(per_frame))
    mean = {o: float(np.mean([s[o] for s in per_frame])) for o in range(-k, k + 1)}
    best = min(mean, key=mean.get)
    offset = best if best != 0 and mean[best] <= (1.0 - config.min_gain) * mean[0] else 0
    return SyncEstimate(offset=offset, chamfer_px=mean, informative_frames=len(per_frame))


def paired_rows(num_frames: int, offset: int) -> tuple[np.ndarray, np.ndarray]:
    """(colour rows, depth rows) of the frames that have a partner at ``offset``; the ends lose |offset|."""
    colour = np.arange(max(0, -offset), min(num_frames, num_frames - offset))
    return colour, colour + offset
