"""frames: the gripper-aligned frame and raw width per frame, from the 3D hand landmarks.

Opening axis thumb→index, approach axis from the palm towards the grasp point, origin at the
thumb–index midpoint (docs/conventions.md). A degenerate hand (tips coincident, or collinear with
the palm) is flagged with its reason; its pose is all-NaN and marked invalid, so no downstream
stage can mistake it for a measurement. A fingertip hidden behind the grasped object does not
steer the opening axis: the episode's palm-frame model of that axis, learned from the frames
where lifting saw both tips, takes over in proportion (`ved_data.retarget.opening_axis`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ved_data import artifacts
from ved_data.recipe import Recipe
from ved_data.retarget.gripper_frame import GripperFrameConfig, episode_gripper_frames
from ved_data.stages.base import RunOptions, Stage, StageContext


class FramesStage(Stage):
    name = "frames"
    version = 2  # 2: hidden-tip-robust opening axis (opening_axis.refine_tips); needs hands v4 columns (measured_cam, tip_measured)
    depends_on = ("hands",)

    def params(self, recipe: Recipe, options: RunOptions) -> dict[str, Any]:
        return GripperFrameConfig(**recipe.frames).model_dump(mode="json")

    def run(self, ctx: StageContext) -> None:
        landmarks = artifacts.load_table(ctx.inputs["hands"] / artifacts.LANDMARKS_TABLE)
        points = landmarks["landmarks_cam"].astype(np.float64)
        points[~landmarks["valid"].astype(bool)] = np.nan
        frames = episode_gripper_frames(points, landmarks["measured_cam"], landmarks["tip_measured"].astype(bool),
                                        GripperFrameConfig(**ctx.recipe.frames))
        artifacts.write_table(
            ctx.output / artifacts.GRIPPER_TABLE,
            {
                "frame_index": landmarks["frame_index"],
                "T_cam_gripper": frames.T_cam_gripper.astype(np.float64),
                "raw_width": frames.raw_width.astype(np.float64),
                "valid": frames.valid,
                "flag": frames.flag.astype(np.int8),
                "axis_change_deg": frames.axis_change_deg.astype(np.float32),
            },
        )
        for name, count in frames.flag_counts().items():
            if name != "ok" and count:
                ctx.count(f"flagged_{name}", count)
        ctx.count("valid_frames", int(frames.valid.sum()))
        ctx.count("axis_refined_frames", int(np.count_nonzero(frames.axis_change_deg > 0)))
