"""Which robot, which gripper, where the camera is: the `[robot]` section of a recipe.

The defaults describe a Franka Emika Panda with its Franka Hand, from the URDF that the
`example-robot-data` package ships. A gripper model is described by three things only (the
recipe's "TCP offset and width map per gripper model"):

- the link the gripper is mounted on (`tcp_link`) and the TCP's offset in it (`tcp_offset`),
- the opening and approach axes in that link's frame, which fix the CER frame (x = opening,
  z = approach, y = z × x; docs/conventions.md),
- the two finger links: the width is their separation along the opening axis, mapped to the
  CER's width by `width_scale` and `width_offset` (so a gripper whose joint reports half the
  opening, or whose pads sit inside the link origins, needs no code).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from ved_data.errors import VedError
from ved_data.recipe import PAPER_MASK_DILATION_PX

# Franka Hand (franka_description): the TCP sits 0.1034 m along the hand's z axis, between the pads.
FRANKA_HAND_TCP_OFFSET_M = (0.0, 0.0, 0.1034)
# Depth band around the rendered robot inside which a pixel of the dilated mask is removed: the
# dilation covers calibration and joint-reading error in the image, the band keeps the scene seen
# right behind (or in front of) the robot's outline, which the dilation would otherwise eat.
DEFAULT_DEPTH_MARGIN_M = 0.03


class RobotError(VedError, ValueError):
    """A robot description, configuration or state is unusable (names the file or field)."""


class RobotConfig(BaseModel):
    """A robot, its gripper model and its camera, validated from a recipe's `[robot]` section."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    urdf: str = Field(default="example-robot-data:panda", description="a .urdf path, or PACKAGE:ROBOT of a robot a package ships")
    geometry: Literal["collision", "visual"] = Field(default="collision", description="meshes the mask is rendered from")
    base_link: str = "panda_link0"
    tcp_link: str = "panda_hand"
    tcp_offset: tuple[float, float, float] = FRANKA_HAND_TCP_OFFSET_M
    opening_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    approach_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    finger_links: tuple[str, str] = ("panda_leftfinger", "panda_rightfinger")
    width_scale: float = Field(default=1.0, gt=0)
    width_offset: float = 0.0
    T_cam_base: tuple[tuple[float, float, float, float], ...] | None = Field(
        default=None, description="4x4 robot base pose in the camera frame (extrinsics); None = given per call"
    )
    dilation_px: int = Field(default=PAPER_MASK_DILATION_PX, ge=0)
    depth_margin_m: float | None = Field(default=DEFAULT_DEPTH_MARGIN_M, gt=0, description="None removes the whole dilated mask")

    @field_validator("opening_axis", "approach_axis")
    @classmethod
    def _unit(cls, axis: tuple[float, float, float]) -> tuple[float, float, float]:
        norm = float(np.linalg.norm(axis))
        if not norm > 0:
            raise ValueError("an axis must be a non-zero 3-vector")
        return tuple(float(a) / norm for a in axis)

    @field_validator("T_cam_base")
    @classmethod
    def _rigid(cls, matrix):
        if matrix is None:
            return None
        T = np.asarray(matrix, dtype=np.float64)
        if T.shape != (4, 4) or np.abs(T[:3, :3].T @ T[:3, :3] - np.eye(3)).max() > 1e-4 or np.abs(T[3] - (0, 0, 0, 1)).max() > 1e-9:
            raise ValueError("T_cam_base must be a 4x4 rigid transform")
        return matrix

    def model_post_init(self, _: Any) -> None:
        if abs(float(np.dot(self.opening_axis, self.approach_axis))) > 1e-6:
            raise RobotError(f"robot: opening_axis {self.opening_axis} and approach_axis {self.approach_axis} must be orthogonal")

    def R_tcp_gripper(self) -> np.ndarray:
        """(3, 3) rotation from the CER gripper frame to the TCP link's frame (columns x, y, z)."""
        x, z = np.asarray(self.opening_axis), np.asarray(self.approach_axis)
        return np.stack([x, np.cross(z, x), z], axis=1)

    def extrinsics(self) -> np.ndarray | None:
        return None if self.T_cam_base is None else np.asarray(self.T_cam_base, dtype=np.float64)


def robot_config(section: dict[str, Any] | None, source: str = "recipe") -> RobotConfig:
    """A `RobotConfig` from a recipe's `[robot]` dict, every problem in one message."""
    try:
        return RobotConfig.model_validate(section or {})
    except ValidationError as error:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in error.errors())
        raise RobotError(f"{source}: invalid [robot] section: {problems}") from error
