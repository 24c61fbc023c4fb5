"""Named hard conditions of real captures, as switchable options of a synthetic episode.

Why: the clean generated bench said mask IoU 0.98 while real captures lost the forearm and cut
the held object (issue #11). Each condition below reproduces one way a real capture failed, so
a benchmark can report the mask per condition against exact ground truth:

- ``detached_forearm``: the forearm is not depth-connected to the hand. A band across the arm
  a few centimetres up from the wrist (a sleeve cuff, ToF invalid pixels) carries no depth, and
  the forearm beyond it wears a fabric sleeve (another colour than the skin).
- ``small_held_object``: a small foam block (2.0-2.8 cm) in skin-like or white colours pinched
  between thumb and index, so the object sits inside the hand's silhouette and near its depth.
- ``overexposed``: the camera's exposure is set for a darker scene: lit skin clips to
  near-white, against a white back wall.
- ``silhouette_band``: a ToF-like band of invalid and mixed ("flying") depth along the forearm's
  silhouette (in the real capture, its top edge), SILHOUETTE_BAND_INSIDE_PX inside the arm and
  SILHOUETTE_BAND_OUTSIDE_PX outside it (at 640 px width; scaled with the width).
- ``arm_from_border``: a static camera with the arm reaching in from the image border: the
  forearm is long enough to always leave the image and the approach starts with the hand out of
  view (or entering at the border).

All default to off, so a default config renders exactly what it rendered before these existed.
The artefacts draw their random numbers from their own generator (seeded [seed, frame,
CONDITION_STREAM]) so switching a condition on changes nothing but what that condition does.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, fields

import cv2
import numpy as np

logger = logging.getLogger(__name__)

CONDITION_STREAM = 1_000_003
"""Seed word of the conditions' own random generators (never a frame index)."""

# detached_forearm
CUFF_START_RANGE_M = (0.03, 0.06)
"""Where the invalid band across the arm starts, measured from the wrist along the forearm."""
CUFF_WIDTH_RANGE_M = (0.012, 0.025)
"""How long (along the arm) the band without depth is."""
SLEEVE_PALETTE = np.array([
    [0.05, 0.07, 0.16],  # navy
    [0.30, 0.30, 0.30],  # grey
    [0.55, 0.10, 0.08],  # red
    [0.70, 0.68, 0.62],  # off-white
])
"""Linear-RGB albedos the sleeve is drawn from."""

# small_held_object
SMALL_OBJECT_WIDTH_RANGE = (0.020, 0.028)
SMALL_OBJECT_HEIGHT_RANGE = (0.028, 0.040)
FOAM_PALETTE = np.array([
    [0.80, 0.55, 0.40],  # beige, close to the skin albedo
    [0.85, 0.85, 0.80],  # white
    [0.85, 0.62, 0.20],  # orange-yellow
])
"""Linear-RGB albedos of the small foam block."""

# overexposed
OVEREXPOSURE_GAIN = 1.9
"""Linear exposure factor applied to the whole image before sRGB encoding (clips lit skin)."""
WHITE_WALL_ALBEDO = np.array([0.86, 0.86, 0.84])

# silhouette_band
SILHOUETTE_BAND_INSIDE_PX = 9
SILHOUETTE_BAND_OUTSIDE_PX = 3
"""Widths of the band on the forearm's silhouette at 640 px image width (12 px in all)."""
SILHOUETTE_INVALID_PROBABILITY = 0.5
"""Share of band pixels without depth; the others hold a mix of arm and background depth."""
FOREARM_PART_START_M = 0.02
"""A hand-surface point this far (or more) from the wrist along the forearm counts as forearm."""

# arm_from_border
BORDER_FOREARM_LENGTH_M = 0.65
BORDER_ENTRY_DISTANCE_RANGE_M = (0.42, 0.50)
"""How far back along the arm (and 0.12-0.16 m up) the approach starts."""
BORDER_ENTRY_RISE_RANGE_M = (0.12, 0.16)

FLYING_TOLERANCE_M = 0.01
"""Ground truth calls a valid depth reading 'flying' when it is off the true surface by more than
max(this, 4 sigma of the sensor noise at that depth)."""
FLYING_SIGMA_FACTOR = 4.0


@dataclass(frozen=True)
class Conditions:
    """Which hard real-capture conditions an episode has (see the module docstring)."""

    detached_forearm: bool = False
    small_held_object: bool = False
    overexposed: bool = False
    silhouette_band: bool = False
    arm_from_border: bool = False

    @property
    def active(self) -> tuple[str, ...]:
        """Names of the conditions switched on, in declaration order."""
        return tuple(f.name for f in fields(self) if getattr(self, f.name))

    @property
    def any(self) -> bool:
        return bool(self.active)

    @classmethod
    def from_names(cls, names: "tuple[str, ...] | list[str]") -> "Conditions":
        known = {f.name for f in fields(cls)}
        unknown = set(names) - known
        if unknown:
            raise ValueError(f"unknown condition(s) {sorted(unknown)}; known: {sorted(known)}")
        return cls(**{name: True for name in names})


CONDITION_NAMES = tuple(f.name for f in fields(Conditions))


@dataclass(frozen=True)
class ArmFrame:
    """Where the forearm starts and which way it runs, camera frame (for per-pixel arm labels)."""

    wrist: np.ndarray
    forearm_dir: np.ndarray


def arm_axial_coordinate(hand_depth_m: np.ndarray, rays: np.ndarray, arm: ArmFrame) -> np.ndarray:
    """(H, W) distance (m) of each pixel's hand-surface point from the wrist along the forearm
    direction (negative on the hand side); NaN where the ray misses the hand.

    rays: (H, W, 3) camera rays with z = 1, so a point is ray · z.
    """
    finite = np.isfinite(hand_depth_m)
    points = rays * np.where(finite, hand_depth_m, 0.0)[..., None]
    s = (points - arm.wrist) @ arm.forearm_dir
    return np.where(finite, s, np.nan)


def forearm_pixels(mask: np.ndarray, axial_m: np.ndarray) -> np.ndarray:
    """(H, W) bool: embodiment pixels that show the forearm rather than the hand."""
    with np.errstate(invalid="ignore"):
        return mask & (axial_m >= FOREARM_PART_START_M)


def scaled_px(px: int, width: int) -> int:
    """A pixel width given at 640 px image width, for an image `width` px wide (at least 1)."""
    return max(1, int(round(px * width / 640.0)))


def silhouette_band(mask: np.ndarray, part: np.ndarray, inside_px: int, outside_px: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels of a band along the silhouette of `part` (the forearm) of the embodiment `mask`.

    Returns (band, source_v, source_u), all (H, W): band pixels are `part` pixels within
    `inside_px` of a non-embodiment pixel, and non-embodiment pixels within `outside_px` of a
    `part` pixel; source_(v, u) is, for those outside pixels, the nearest `part` pixel (its depth
    mixes into the band), else the pixel itself. The image border is not an edge (the arm leaves
    the image there), so the mask is extended beyond it by replication.
    """
    h, w = mask.shape
    pad = inside_px + 1
    padded = cv2.copyMakeBorder(mask.astype(np.uint8), pad, pad, pad, pad, cv2.BORDER_REPLICATE)
    to_outside = cv2.distanceTransform(padded, cv2.DIST_L2, 5)[pad:-pad, pad:-pad]
    inside = part & (to_outside <= inside_px)
    # Distance to the nearest forearm pixel, with that pixel's label to find where it is.
    dist, labels = cv2.distanceTransformWithLabels((~part).astype(np.uint8), cv2.DIST_L2, 5,
                                                   labelType=cv2.DIST_LABEL_PIXEL)
    outside = ~mask & (dist <= outside_px) & part.any()
    zero_v, zero_u = np.nonzero(part)  # label k (1-based) = k-th forearm pixel in row-major order
    rows, cols = np.indices((h, w))
    source_v, source_u = rows.copy(), cols.copy()
    if zero_v.size:
        k = labels[outside] - 1
        source_v[outside], source_u[outside] = zero_v[k], zero_u[k]
    return inside | outside, source_v, source_u


def silhouette_band_depth(depth_m: np.ndarray, mask: np.ndarray, forearm: np.ndarray, hand_depth_m: np.ndarray,
                          scene_depth_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Depth with a band along the forearm's silhouette made invalid (0) or mixed between arm and
    background depth (ToF mixed pixels)."""
    width = depth_m.shape[1]
    band, source_v, source_u = silhouette_band(mask, forearm, scaled_px(SILHOUETTE_BAND_INSIDE_PX, width),
                                               scaled_px(SILHOUETTE_BAND_OUTSIDE_PX, width))
    fg = hand_depth_m[source_v, source_u]
    bg = scene_depth_m
    mixable = band & np.isfinite(fg) & (bg > 0)
    mix = rng.random(depth_m.shape)
    invalid = band & ((rng.random(depth_m.shape) < SILHOUETTE_INVALID_PROBABILITY) | ~mixable)
    fg = np.where(np.isfinite(fg), fg, 0.0)
    mixed = np.where(mixable, fg + mix * (bg - fg), 0.0)
    out = np.where(band, mixed, depth_m)
    return np.where(invalid, 0.0, out).astype(np.float32)


def cuff_band(mask: np.ndarray, axial_m: np.ndarray, cuff_start_m: float, cuff_width_m: float) -> np.ndarray:
    """(H, W) bool: embodiment pixels across the arm between cuff_start and cuff_start + width."""
    with np.errstate(invalid="ignore"):
        return mask & (axial_m >= cuff_start_m) & (axial_m < cuff_start_m + cuff_width_m)


def sleeve_pixels(mask: np.ndarray, axial_m: np.ndarray, cuff_start_m: float) -> np.ndarray:
    """(H, W) bool: embodiment pixels covered by the sleeve (from the cuff on, up the arm)."""
    with np.errstate(invalid="ignore"):
        return mask & (axial_m >= cuff_start_m)


def depth_artifact_truth(clean_m: np.ndarray, written_m: np.ndarray, sigma_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(invalid, flying) (H, W) bool of a written depth map against the clean render.

    invalid: the clean render has a surface there but the written map has no reading.
    flying: the written reading lies off the true surface by more than
    max(FLYING_TOLERANCE_M, FLYING_SIGMA_FACTOR x the sensor's sigma at that depth).
    """
    invalid = (clean_m > 0) & (written_m <= 0)
    tol = np.maximum(FLYING_TOLERANCE_M, FLYING_SIGMA_FACTOR * sigma_m)
    flying = (written_m > 0) & (np.abs(written_m.astype(np.float64) - clean_m) > tol)
    return invalid, flying

