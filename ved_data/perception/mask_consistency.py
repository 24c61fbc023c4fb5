"""Temporal consistency of an episode's embodiment masks: find the frames whose mask jumps, repair them.

Why: a frame is measured alone, and on real captures one bad frame (a landmark slip, a depth
dropout over the arm) gives a mask that is suddenly much smaller or elsewhere — on one real ToF
episode of 12 *identical* frames one mask shrank to the hand alone and left a third of that
frame's cloud on the arm. The person's arm moves little between frames of a 10-30 fps capture, so
a mask is checked against its neighbours: its area against theirs, and its overlap with them.
A frame that disagrees with neighbours that agree with each other is *untrusted*: its mask is
replaced by the union of its nearest trusted neighbours (covering where the arm can be) and
nothing downstream samples its pixels as background (see ``mask_trusted`` in
``schemas/artifacts.md``).

Thresholds are ratios, not pixels, so they hold at any resolution and distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ved_data.errors import VedError
from ved_data.perception.mask_codec import PackedMaskStore


@dataclass(frozen=True)
class ConsistencyConfig:
    """When a frame's mask disagrees with its neighbours'."""

    window: int = 2
    """Neighbours on each side a frame is compared with."""
    max_area_change: float = 0.35
    """Largest relative difference between a frame's mask area and its neighbours' median."""
    min_overlap: float = 0.5
    """Smallest IoU of a frame's mask with the neighbours' median-area mask it should resemble."""
    max_repair_gap: int = 5
    """An untrusted frame is repaired from trusted neighbours at most this many frames away."""

    def __post_init__(self) -> None:
        if self.window < 1 or not 0 < self.max_area_change or not 0 <= self.min_overlap <= 1:
            raise VedError(f"ConsistencyConfig: window >= 1, max_area_change > 0, min_overlap in [0, 1]; got {self}")


@dataclass
class ConsistencyResult:
    """Per-frame verdicts, ``(T,)`` each."""

    trusted: np.ndarray
    """The mask agrees with its neighbours (or there is nothing to compare with)."""
    repaired: np.ndarray
    """The mask was untrusted and replaced from trusted neighbours."""
    area_change: np.ndarray
    """Relative area difference to the neighbours' median (NaN where not compared)."""
    overlap: np.ndarray
    """IoU with the nearest neighbour whose area is closest to the median (NaN where not compared)."""


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 1.0


def check_mask_consistency(masks: np.ndarray, measured: np.ndarray,
                           config: ConsistencyConfig | None = None) -> ConsistencyResult:
    """Which measured frames' masks agree with their measured neighbours.

    Args:
        masks: ``(T, H, W)`` bool, or a :class:`~ved_data.perception.mask_codec.PackedMaskStore`.
        measured: ``(T,)`` bool, frames whose mask was computed (others are not judged and not trusted).
        config: thresholds.
    """
    config = config or ConsistencyConfig()
    packed = isinstance(masks, PackedMaskStore)
    masks = masks if packed else np.asarray(masks)
    measured = np.asarray(measured, dtype=bool)
    if masks.ndim != 3 or measured.shape != (masks.shape[0],):
        raise VedError(f"check_mask_consistency: masks (T, H, W) and measured (T,), got {masks.shape}, {measured.shape}")
    t = masks.shape[0]
    areas = (masks.areas() if packed else masks.reshape(t, -1).sum(axis=1)).astype(np.float64)
    trusted = measured.copy()
    area_change = np.full(t, np.nan)
    overlap = np.full(t, np.nan)
    measured_rows = np.flatnonzero(measured)
    for position, row in enumerate(measured_rows):             # frames: one comparison each
        lo, hi = max(0, position - config.window), min(len(measured_rows), position + config.window + 1)
        neighbours = np.concatenate([measured_rows[lo:position], measured_rows[position + 1:hi]])
        if neighbours.size < 2:
            continue
        reference = np.median(areas[neighbours])
        if reference <= 0:
            continue
        area_change[row] = abs(areas[row] - reference) / reference
        closest = neighbours[np.argmin(np.abs(areas[neighbours] - reference) + 1e-3 * np.abs(neighbours - row))]
        overlap[row] = _iou(masks[row], masks[closest])
        # Disagreement counts only when the neighbours agree among themselves (else it is motion).
        spread = (areas[neighbours].max() - areas[neighbours].min()) / reference
        neighbours_agree = spread <= config.max_area_change
        if neighbours_agree and (area_change[row] > config.max_area_change or overlap[row] < config.min_overlap):
            trusted[row] = False
    repaired = repair_untrusted(masks, trusted, measured, config.max_repair_gap)
    return ConsistencyResult(trusted=trusted, repaired=repaired, area_change=area_change, overlap=overlap)


def repair_untrusted(masks: np.ndarray, trusted: np.ndarray, measured: np.ndarray, max_gap: int) -> np.ndarray:
    """Replace (in place) each measured-but-untrusted mask by the union of its nearest trusted
    neighbours within ``max_gap`` frames (plus its own pixels when it shrank); returns which
    frames were replaced."""
    return fill_from_neighbours(masks, trusted, measured & ~trusted, max_gap, keep_shrunken=True)


def fill_from_neighbours(masks: np.ndarray, sources: np.ndarray, targets: np.ndarray, max_gap: int,
                         keep_shrunken: bool = False) -> np.ndarray:
    """Set (in place) each target frame's mask to the union of the nearest source frames before
    and after it within ``max_gap`` frames; returns which targets were filled.

    With ``keep_shrunken`` a target whose own mask is smaller than that union keeps its own
    pixels too (a shrunken mask is still right where it is; a swollen one is not trusted anywhere).

    masks: ``(T, H, W)`` bool; sources, targets: ``(T,)`` bool.
    """
    t = len(sources)
    index = np.arange(t)
    previous = np.maximum.accumulate(np.where(sources, index, -1))
    following = np.minimum.accumulate(np.where(sources, index, t)[::-1])[::-1]
    filled = np.zeros(t, dtype=bool)
    for row in np.flatnonzero(targets):                    # frames, each one union of two masks
        picks = [s for s in (previous[row], following[row]) if 0 <= s < t and s != row and abs(s - row) <= max_gap]
        if not picks:
            continue
        union = np.logical_or.reduce([masks[s] for s in picks])
        if keep_shrunken:
            own = masks[row]
            if own.sum() <= union.sum():
                union |= own
        masks[row] = union
        filled[row] = True
    return filled
