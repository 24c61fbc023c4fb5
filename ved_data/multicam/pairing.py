"""Time alignment of an extra camera to the reference camera: nearest timestamp within a tolerance.

Cameras of a rig are rarely hardware-triggered together: each runs its own clock at (nearly) the
same rate, so frame k of one camera is not frame k of another. Each reference frame takes the
extra camera's frame nearest to it in time, if that frame is within the tolerance; farther than
that the two views show different instants (a moving hand would be masked in the wrong place), so
the reference frame goes on without that camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ved_data.errors import CaptureError

#: The default tolerance as a fraction of the reference camera's frame period: half a period is the
#: most two free-running cameras at the same rate can be apart, so a partner is found whenever one exists.
DEFAULT_TOLERANCE_FRAMES = 0.5


@dataclass(frozen=True)
class PairingConfig:
    """How extra cameras' frames are matched to reference frames."""

    tolerance_frames: float = DEFAULT_TOLERANCE_FRAMES
    """Largest time difference of a pair, in reference frame periods (1 / fps)."""

    def __post_init__(self) -> None:
        if not self.tolerance_frames > 0:
            raise CaptureError(f"pairing tolerance must be > 0 frame periods, got {self.tolerance_frames}")

    def tolerance_s(self, fps: float) -> float:
        return self.tolerance_frames / fps


def nearest_frames(reference_s: np.ndarray, camera_s: np.ndarray, tolerance_s: float) -> tuple[np.ndarray, np.ndarray]:
    """For each reference timestamp, the index of the camera frame nearest in time, or -1 beyond `tolerance_s`.

    Args:
        reference_s: (T,) increasing reference timestamps, seconds.
        camera_s: (T_c,) increasing timestamps of the extra camera on the same clock, seconds.
        tolerance_s: largest |dt| of a pair (inclusive).

    Returns:
        index: (T,) int64 camera frame per reference frame, -1 where none lies within the tolerance.
        dt: (T,) float64 camera minus reference time of the nearest frame (NaN when the camera has none).
    """
    reference_s = np.asarray(reference_s, dtype=np.float64)
    camera_s = np.asarray(camera_s, dtype=np.float64)
    if len(camera_s) == 0:
        return np.full(len(reference_s), -1, dtype=np.int64), np.full(len(reference_s), np.nan)
    right = np.clip(np.searchsorted(camera_s, reference_s), 0, len(camera_s) - 1)
    left = np.clip(right - 1, 0, len(camera_s) - 1)
    pick_left = np.abs(camera_s[left] - reference_s) <= np.abs(camera_s[right] - reference_s)
    index = np.where(pick_left, left, right).astype(np.int64)
    dt = camera_s[index] - reference_s
    index[np.abs(dt) > tolerance_s] = -1
    return index, dt
