"""Task phases from the gripper width and speed, per-episode overrides, and recovery-eligible flags.

Why: the paper's diagnostics are phase-wise, and configuration-decorrelation augmentation may
only perturb *recovery-eligible* states (free-space approach / pre-grasp, retreat; gripper
open; not in contact). Both need a phase per frame. Codes (docs/conventions.md):
0 approach, 1 grasp, 2 transport, 3 release, 4 retreat.

Segmentation (one grasp per episode):
1. the width is median-filtered (a median keeps monotone ramps and plateaus exactly and drops
   isolated spikes), then its open and closed levels are estimated robustly: percentiles give
   provisional levels, the medians of the frames near each level refine them;
2. the *main closed plateau* is the longest closed stretch of a Schmitt trigger: it closes at
   a frame within `closed_fraction` of the range above the closed level and re-opens only at a
   frame past the middle of the range, so width noise while holding (a partly hidden thumb)
   does not cut the hold short; it ends at its last frame near the closed level. Shorter closures are
   ignored (absorbed by the phases around);
3. the closing ramp is the stretch between the last open frame before the plateau and the
   plateau; a line fitted to it is intersected with the open and closed levels, which places
   the grasp start and the "fully closed" frame to sub-frame precision on linear ramps and
   does not depend on where the thresholds cut the ramp. The opening ramp after the plateau
   gives release start and end the same way; a hand that re-opens less wide than the open
   level (but past the middle of the range) ends its release at its widest frame after the hold;
4. grasp runs from the closing start until the hand, at rest for the grasp, starts moving
   (speed above `moving_speed`, from a local-linear slope of the positions, searched from the
   stillest frame of the closing ramp rather than from its end: with a partly hidden thumb the
   width can keep drifting after the hand has left); transport from then until the release
   starts; retreat after the release ends.

An episode without an observed open -> closed transition (width swing under
`min_width_range`, never closed, or closed from the first frame) is **all approach**. An
episode that never re-opens has no release and no retreat.

Override sidecar `phases.json` in the episode folder, one of:
    {"boundaries": {"grasp": 12, "transport": 20, "release": 41, "retreat": 50}}
        first frame of each listed phase; unlisted phases keep their detected start, which
        must stay in order with the listed ones (else `CaptureError`: list them too); frames
        before the first phase are approach; a boundary at or beyond the episode length means
        that phase does not occur.
    {"per_frame": [0, 0, 1, 1, 2, ...]}
        the full phase list, one code per frame.
Other keys (e.g. "note") are ignored.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ved_data.errors import CaptureError
from ved_data.retarget.width_map import DEFAULT_CLOSED_THRESHOLD_M

logger = logging.getLogger(__name__)

PHASE_OVERRIDE_FILENAME = "phases.json"
# Default minimum distance (m) between the CER and the scene for a frame to be recovery-eligible.
DEFAULT_MIN_CONTACT_DISTANCE_M = 0.02
# Default speed (m/s) of the gripper origin above which the closed hand counts as moving.
DEFAULT_MOVING_SPEED = 0.05


class Phase(IntEnum):
    """Phase codes of docs/conventions.md."""

    APPROACH = 0
    GRASP = 1
    TRANSPORT = 2
    RELEASE = 3
    RETREAT = 4


class PhaseConfig(BaseModel):
    """Settings of phase segmentation and recovery eligibility (recipe section `[phases]`)."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    median_window: int = Field(default=5, ge=1)
    """Median filter length (frames) applied to the width before segmentation."""
    open_percentile: float = Field(default=90.0, gt=50, le=100)
    """Percentile of the width giving the provisional open level."""
    closed_percentile: float = Field(default=10.0, ge=0, lt=50)
    """Percentile of the width giving the provisional closed level."""
    min_width_range: float = Field(default=0.01, gt=0)
    """Open-closed swing (m) below which the episode has no grasp (all approach)."""
    closed_fraction: float = Field(default=0.2, gt=0, lt=0.5)
    """Frames within this fraction of the range above the closed level are 'closed'."""
    open_fraction: float = Field(default=0.8, gt=0.5, lt=1)
    """Frames above this fraction of the range are 'open'."""
    moving_speed: float = Field(default=DEFAULT_MOVING_SPEED, gt=0)
    """Speed (m/s) above which the closed gripper counts as transporting."""
    speed_half_window: int = Field(default=3, ge=1)
    """Half window (frames) of the local-linear slope giving the speed."""
    closed_threshold: float = Field(default=DEFAULT_CLOSED_THRESHOLD_M, ge=0)
    """Recovery eligibility: the gripper must be wider than this (m), as in `WidthMapConfig`."""
    min_contact_distance: float = Field(default=DEFAULT_MIN_CONTACT_DISTANCE_M, ge=0)
    """Recovery eligibility: the CER must be farther than this (m) from the scene points."""
    eligible_phases: tuple[int, ...] = (int(Phase.APPROACH), int(Phase.RETREAT))
    """Recovery eligibility: phases whose frames may be perturbed."""


@dataclass(frozen=True)
class PhaseOverride:
    """A parsed `phases.json`: exactly one of `boundaries` (phase name -> first frame) or `per_frame` (T,)."""

    boundaries: dict[str, int] | None = None
    per_frame: np.ndarray | None = None

    def apply(self, phase: np.ndarray) -> np.ndarray:
        """Same as `apply_phase_override(phase, self)`."""
        return apply_phase_override(phase, self)


# --------------------------------------------------------------------------- segmentation


def segment_phases(
    width: np.ndarray, positions: np.ndarray, fps: float, config: PhaseConfig | None = None
) -> np.ndarray:
    """Phase code per frame `(T,)` int8 from the gripper width `(T,)` (m) and origin positions `(T, 3)` (m)."""
    width = np.asarray(width, dtype=np.float64)
    positions = np.asarray(positions, dtype=np.float64)
    n = width.shape[0] if width.ndim == 1 else -1
    if width.ndim != 1 or positions.shape != (n, 3):
        raise ValueError(f"segment_phases: expected width (T,) and positions (T, 3), got {width.shape}, {positions.shape}")
    if not fps > 0:
        raise ValueError(f"segment_phases: fps must be positive, got {fps}")
    config = config or PhaseConfig()
    phase = np.full(n, Phase.APPROACH, dtype=np.int8)
    if n < 3 or not np.any(np.isfinite(width)):
        return phase

    w = _median_filter(_fill_nan(width), config.median_window)
    levels = _width_levels(w, config)
    if levels is None:
        return phase
    lo, hi = levels
    closed_level = lo + config.closed_fraction * (hi - lo)
    open_level = lo + config.open_fraction * (hi - lo)
    closed = w <= closed_level
    is_open = w >= open_level

    plateau = _longest_run(_closed_state(closed, w >= 0.5 * (lo + hi)))
    if plateau is None:
        return phase
    c0, c1 = plateau  # inclusive first/last frame of the closed stretch
    c1 = c0 + int(np.flatnonzero(closed[c0:c1 + 1])[-1])  # its last frame near the closed level
    before = np.flatnonzero(is_open[:c0])
    if before.size == 0:
        logger.debug("segment_phases: no open frame before the closed plateau: no grasp, all approach")
        return phase
    a = int(before[-1])
    t_open, t_closed = _ramp_crossings(w, a, c0, hi, lo)
    grasp_start = int(np.clip(np.round(t_open), 0, a))
    closed_at = int(np.clip(np.round(t_closed), a + 1, c1))

    after = np.flatnonzero(is_open[c1 + 1:]) + c1 + 1
    reopened_level = hi
    widest = c1 + 1 + int(np.argmax(w[c1 + 1:])) if c1 + 1 < n else None
    if after.size:
        b = int(after[0])
    elif widest is not None and w[widest] > 0.5 * (lo + hi) and widest < n - 1:
        b, reopened_level = widest, float(w[widest])  # re-opened less wide than at the start
    elif w[-1] > closed_level:
        b = n - 1  # opening started, episode ends before fully open
    else:
        b = None
    if b is not None:
        t_release, t_opened = _ramp_crossings(w, c1, b, lo, reopened_level)
        release_start = int(np.clip(np.round(t_release), closed_at, b))
        release_end = int(np.clip(np.round(t_opened), release_start + 1, n))
    else:
        release_start = release_end = n

    speed = _speed(_fill_nan(positions), fps, config.speed_half_window)
    # the hand comes to rest to grasp: transport starts when it moves again after its stillest
    # frame of the closing (a noisy width can place `closed_at` after the hand already left)
    rest = grasp_start + int(np.argmin(speed[grasp_start:closed_at + 1]))
    moving = np.flatnonzero(speed[rest:release_start] > config.moving_speed)
    transport_start = max(rest + int(moving[0]), grasp_start + 1) if moving.size else release_start

    phase[grasp_start:transport_start] = Phase.GRASP
    phase[transport_start:release_start] = Phase.TRANSPORT
    phase[release_start:release_end] = Phase.RELEASE
    phase[release_end:] = Phase.RETREAT
    return phase


def _fill_nan(values: np.ndarray) -> np.ndarray:
    """Replace non-finite rows of `(T,)` or `(T, D)` by linear interpolation over finite ones (edges held)."""
    values = np.array(values, dtype=np.float64)
    flat = values.reshape(values.shape[0], -1)
    good = np.all(np.isfinite(flat), axis=1)
    if not good.any():
        return np.zeros_like(values)
    if good.all():
        return values
    frames = np.arange(flat.shape[0])
    for d in range(flat.shape[1]):
        flat[:, d] = np.interp(frames, frames[good], flat[good, d])
    return flat.reshape(values.shape)


def _median_filter(values: np.ndarray, window: int) -> np.ndarray:
    """Centred running median of `(T,)` with edge padding; `window` rounded up to odd."""
    half = window // 2
    if half == 0:
        return values.copy()
    padded = np.pad(values, half, mode="edge")
    return np.median(np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1), axis=1)


def _width_levels(w: np.ndarray, config: PhaseConfig) -> tuple[float, float] | None:
    """Robust (closed, open) width levels, or None when the swing is below `min_width_range`."""
    lo, hi = np.percentile(w, [config.closed_percentile, config.open_percentile])
    if hi - lo < config.min_width_range:
        logger.debug("segment_phases: width swing %.4f m below %.4f m: no grasp", hi - lo, config.min_width_range)
        return None
    near_closed = w <= lo + config.closed_fraction * (hi - lo)
    near_open = w >= lo + config.open_fraction * (hi - lo)
    return float(np.median(w[near_closed])), float(np.median(w[near_open]))


def _closed_state(closed: np.ndarray, reopened: np.ndarray) -> np.ndarray:
    """(T,) bool Schmitt-trigger state: True from a `closed` frame until the next `reopened` frame."""
    n = closed.shape[0]
    frame = np.arange(n)
    last_closed = np.maximum.accumulate(np.where(closed, frame, -1))
    last_open = np.maximum.accumulate(np.where(reopened, frame, -1))
    return (last_closed >= 0) & (last_closed > last_open)


def _longest_run(mask: np.ndarray) -> tuple[int, int] | None:
    """(first, last) inclusive frame of the longest run of True (earliest on ties), or None."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    if starts.size == 0:
        return None
    j = int(np.argmax(stops - starts))
    return int(starts[j]), int(stops[j] - 1)


def _ramp_crossings(w: np.ndarray, first: int, last: int, level_from: float, level_to: float) -> tuple[float, float]:
    """Frames (float) where a line fitted to `w[first..last]` crosses `level_from` and `level_to`.

    Falls back to the ramp's ends when the fit is flat or slopes the wrong way.
    """
    frames = np.arange(first, last + 1, dtype=np.float64)
    slope, intercept = np.polyfit(frames, w[first:last + 1], 1)
    if slope == 0 or np.sign(slope) != np.sign(level_to - level_from):
        return float(first), float(last)
    return (level_from - intercept) / slope, (level_to - intercept) / slope


def _speed(positions: np.ndarray, fps: float, half_window: int) -> np.ndarray:
    """(T,) speed (m/s) from the slope of a local line fit over 2h+1 frames (one-sided at the ends)."""
    n = positions.shape[0]
    w = min(2 * half_window + 1, n)
    starts = np.clip(np.arange(n) - half_window, 0, n - w)
    index = starts[:, None] + np.arange(w)
    u = index - index.mean(axis=1, keepdims=True)
    y = positions[index]
    slope = np.sum(u[..., None] * (y - y.mean(axis=1, keepdims=True)), axis=1) / np.sum(u * u, axis=1)[:, None]
    return np.linalg.norm(slope, axis=1) * fps


# --------------------------------------------------------------------------- overrides


def load_phase_override(path: Path | str) -> PhaseOverride | None:
    """Parse a `phases.json` sidecar (format in the module docstring); None if the file does not exist.

    `path` may be the file or the episode folder holding `phases.json`.
    """
    path = Path(path)
    if path.is_dir():
        path = path / PHASE_OVERRIDE_FILENAME
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise CaptureError(f"cannot read phase override ({error})", path=path) from error
    if not isinstance(data, dict) or ("boundaries" in data) == ("per_frame" in data):
        raise CaptureError('phase override must be an object with exactly one of "boundaries" or "per_frame"', path=path)
    if "per_frame" in data:
        codes = data["per_frame"]
        valid_codes = {int(p) for p in Phase}
        if not isinstance(codes, list) or not all(isinstance(c, int) and c in valid_codes for c in codes):
            raise CaptureError(f'"per_frame" must be a list of phase codes {sorted(valid_codes)}', path=path)
        return PhaseOverride(per_frame=np.asarray(codes, dtype=np.int8))
    boundaries = data["boundaries"]
    names = {p.name.lower() for p in Phase}
    if not isinstance(boundaries, dict):
        raise CaptureError('"boundaries" must map phase names to first frames', path=path)
    problems = [f"{k!r}: unknown phase (expected {sorted(names)})" for k in boundaries if k not in names]
    problems += [f"{k!r}: {v!r} is not a frame index >= 0" for k, v in boundaries.items()
                 if k in names and not (isinstance(v, int) and not isinstance(v, bool) and v >= 0)]
    if boundaries.get("approach", 0) != 0:
        problems.append('"approach" always starts at frame 0')
    given = [(int(Phase[k.upper()]), v) for k, v in boundaries.items() if k in names and isinstance(v, int)]
    given.sort()
    problems += [f"{Phase(p).name.lower()} starts at {v}, before {Phase(q).name.lower()} at {u}"
                 for (q, u), (p, v) in zip(given, given[1:]) if v < u]
    if problems:
        raise CaptureError("invalid phase override: " + "; ".join(problems), path=path)
    return PhaseOverride(boundaries={k: int(v) for k, v in boundaries.items() if k != "approach"})


def apply_phase_override(phase: np.ndarray, override: PhaseOverride | None) -> np.ndarray:
    """Phases `(T,)` int8 after applying an override (a copy; `override=None` returns the input's copy)."""
    phase = np.asarray(phase)
    if phase.ndim != 1:
        raise ValueError(f"apply_phase_override: expected phase (T,), got {phase.shape}")
    n = phase.shape[0]
    if override is None:
        return phase.astype(np.int8)
    if override.per_frame is not None:
        if override.per_frame.shape != (n,):
            raise CaptureError(f"phase override has {override.per_frame.shape[0]} frames, the episode {n}")
        return override.per_frame.astype(np.int8)

    phases = [p for p in Phase if p != Phase.APPROACH]
    detected = np.array([np.argmax(phase >= p) if np.any(phase >= p) else n for p in phases], dtype=np.int64)
    starts = detected.copy()
    fixed = np.zeros(len(phases), dtype=bool)
    for j, p in enumerate(phases):
        if p.name.lower() in override.boundaries:
            starts[j] = min(override.boundaries[p.name.lower()], n)
            fixed[j] = True
    # a detected start may only stand where it keeps the order with the listed ones; otherwise
    # the sidecar is ambiguous (what happens to the squeezed phase?) and must list it too
    conflicts = [
        f"detected {phases[j].name.lower()} start {starts[j]} is out of order with the listed "
        f"{phases[k].name.lower()} start {starts[k]}"
        for j in np.flatnonzero(~fixed) for k in np.flatnonzero(fixed)
        if detected[j] < n and ((k < j and starts[j] < starts[k]) or (k > j and starts[j] > starts[k]))
    ]
    if conflicts:
        raise CaptureError("phase override: " + "; ".join(conflicts) + "; list those phases in phases.json too")
    for j in np.flatnonzero(~fixed & (detected >= n)):  # absent detected phase: zero length, blocks nothing
        later_fixed = starts[j + 1:][fixed[j + 1:]]
        starts[j] = later_fixed.min() if later_fixed.size else n
    starts = np.maximum.accumulate(starts)

    out = np.full(n, Phase.APPROACH, dtype=np.int8)
    for p, start in zip(phases, starts):
        out[start:] = p
    return out


# --------------------------------------------------------------------------- recovery eligibility


def recovery_eligible(
    phase: np.ndarray,
    width: np.ndarray,
    T_cam_gripper: np.ndarray,
    scene_min_distance: np.ndarray | None,
    config: PhaseConfig | None = None,
) -> np.ndarray:
    """(T,) bool: frames where configuration-decorrelation augmentation may perturb the CER.

    Eligible = phase in `eligible_phases` (approach / pre-grasp, retreat) and gripper open
    (width > `closed_threshold`) and a finite pose and, when `scene_min_distance (T,)` (m,
    CER-to-scene) is given, farther than `min_contact_distance` from the scene. NaN -> not eligible.
    """
    phase = np.asarray(phase)
    width = np.asarray(width, dtype=np.float64)
    T_cam_gripper = np.asarray(T_cam_gripper, dtype=np.float64)
    n = phase.shape[0] if phase.ndim == 1 else -1
    if phase.ndim != 1 or width.shape != (n,) or T_cam_gripper.shape != (n, 4, 4):
        raise ValueError(
            f"recovery_eligible: expected phase (T,), width (T,), T_cam_gripper (T, 4, 4); "
            f"got {phase.shape}, {width.shape}, {T_cam_gripper.shape}"
        )
    config = config or PhaseConfig()
    eligible = np.isin(phase, config.eligible_phases) & (width > config.closed_threshold)
    eligible &= np.all(np.isfinite(T_cam_gripper), axis=(1, 2))
    if scene_min_distance is not None:
        scene_min_distance = np.asarray(scene_min_distance, dtype=np.float64)
        if scene_min_distance.shape != (n,):
            raise ValueError(f"recovery_eligible: expected scene_min_distance ({n},), got {scene_min_distance.shape}")
        eligible &= scene_min_distance > config.min_contact_distance
    return eligible
