"""Map the raw thumb-index distance to the robot gripper's opening width.

Why a map at all: fingertip surface points do not touch at zero distance when a hand pinches
(finger thickness, depth noise), and a hand opens wider than the gripper can. A recipe sets a
linear map per task/operator, `w = clip(scale * d + offset, 0, max_width)`, and a
`closed_threshold` below which the gripper counts as closed. Kept deliberately simple: one
affine map, documented and fitted by eye or from a few calibration frames.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ved_data.recipe import DAHUAN_AG95_MAX_WIDTH_M

# Width (m) at or below which the gripper counts as closed (phase detection, recovery flags).
DEFAULT_CLOSED_THRESHOLD_M = 0.01


class WidthMapConfig(BaseModel):
    """Linear raw-distance -> gripper-width map (recipe section `[width_map]`)."""

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    scale: float = Field(default=1.0, gt=0)
    """Metres of gripper width per metre of thumb-index distance."""
    offset: float = 0.0
    """Added after scaling (m); negative values absorb finger thickness so a pinch maps to ~0."""
    max_width: float = Field(default=DAHUAN_AG95_MAX_WIDTH_M, gt=0)
    """Gripper's maximum opening (m); Dahuan AG-95 by default (recipe `[gripper].max_width`)."""
    closed_threshold: float = Field(default=DEFAULT_CLOSED_THRESHOLD_M, ge=0)
    """Gripper width (m) at or below which the gripper counts as closed."""


def map_width(raw_width: np.ndarray, config: WidthMapConfig | None = None) -> np.ndarray:
    """Gripper widths `(*,)` in [0, max_width] from raw thumb-index distances `(*,)` (m); NaN stays NaN."""
    config = config or WidthMapConfig()
    raw_width = np.asarray(raw_width, dtype=np.float64)
    return np.clip(config.scale * raw_width + config.offset, 0.0, config.max_width)


def is_closed(width: np.ndarray, config: WidthMapConfig | None = None) -> np.ndarray:
    """`(*,)` bool: gripper width at or below `closed_threshold` (NaN -> False)."""
    config = config or WidthMapConfig()
    return np.asarray(width, dtype=np.float64) <= config.closed_threshold
