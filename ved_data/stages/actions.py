"""actions: retargeted, filtered absolute end-effector actions, phases and recovery eligibility.

Raw gripper frames are width-mapped, filtered on SE(3) (outliers, gaps, flips, smoothing), then
turned into the 10-float action `[x, y, z, 6-D rotation, width]` in the camera frame (and the
robot base frame when the capture has extrinsics). The action of frame t is the filtered pose of
frame t+1 — the absolute target the policy should move to next — and the last kept frame of a
span repeats its own pose; `state` is the frame's own pose (the CER the observation shows).
Frames outside the tracked spans are not kept (the episode is trimmed to where the hand is seen).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ved_data import artifacts
from ved_data.capture import CaptureMeta
from ved_data.errors import StageError
from ved_data.geometry.rotations import pose_to_action
from ved_data.recipe import Recipe
from ved_data.retarget.actions import build_actions
from ved_data.retarget.filtering import FilterConfig, filter_trajectory
from ved_data.retarget.phases import (
    PHASE_OVERRIDE_FILENAME,
    PhaseConfig,
    apply_phase_override,
    load_phase_override,
    recovery_eligible,
    segment_phases,
)
from ved_data.retarget.width_map import WidthMapConfig, map_width
from ved_data.stages.base import RunOptions, Stage, StageContext

def width_map_config(recipe: Recipe) -> WidthMapConfig:
    return WidthMapConfig(**{"max_width": recipe.gripper.max_width, **recipe.width_map})


def next_in_span(values: np.ndarray, spans: list[tuple[int, int]]) -> np.ndarray:
    """(T, ...): the value of frame t+1 within each span; a span's last frame keeps its own value."""
    targets = values.copy()
    for start, stop in spans:
        targets[start : stop - 1] = values[start + 1 : stop]
    return targets


class ActionsStage(Stage):
    name = "actions"
    version = 2  # 2: rotations through scipy's Rotation (poses differ by <= 4e-16; float32 actions identical)
    depends_on = ("ingest", "frames")

    def params(self, recipe: Recipe, options: RunOptions) -> dict[str, Any]:
        return {
            "width_map": width_map_config(recipe).model_dump(mode="json"),
            "filter": FilterConfig(**recipe.filter).model_dump(mode="json"),
            "phases": PhaseConfig(**recipe.phases).model_dump(mode="json"),
        }

    def input_fingerprint(self, episode) -> Any:
        """The optional per-episode phase override sidecar is an input too."""
        if episode is None:
            return None
        override = episode.folder / PHASE_OVERRIDE_FILENAME
        return override.read_text() if override.is_file() else None

    def run(self, ctx: StageContext) -> None:
        meta = CaptureMeta.model_validate_json((ctx.inputs["ingest"] / artifacts.CAPTURE_COPY).read_text())
        gripper = artifacts.load_table(ctx.inputs["frames"] / artifacts.GRIPPER_TABLE)
        width_cfg = width_map_config(ctx.recipe)
        width = map_width(gripper["raw_width"], width_cfg)
        filtered = filter_trajectory(
            gripper["T_cam_gripper"], width, gripper["valid"].astype(bool), meta.fps, FilterConfig(**ctx.recipe.filter)
        )
        keep = filtered.keep
        n = len(keep)
        if not keep.any():
            raise StageError(
                f"no tracked span long enough to keep ({int(gripper['valid'].sum())} of {n} frames had a valid gripper frame)"
            )
        for name, value in filtered.stats.items():
            ctx.count(name, value)

        poses = np.where(keep[:, None, None], filtered.T_cam_gripper, np.eye(4))
        widths = np.where(keep, filtered.width, 0.0)
        segment = np.full(n, -1, dtype=np.int64)
        phase = np.zeros(n, dtype=np.int8)
        phase_cfg = PhaseConfig(**ctx.recipe.phases)
        override = load_phase_override(ctx.episode.folder) if ctx.episode else None
        for number, (start, stop) in enumerate(filtered.spans):
            segment[start:stop] = number
            phase[start:stop] = segment_phases(widths[start:stop], poses[start:stop, :3, 3], meta.fps, phase_cfg)
        if override is not None:
            phase = apply_phase_override(phase, override)
            ctx.count("phase_override", 1)
        eligible = recovery_eligible(phase, widths, poses, None, phase_cfg) & keep

        targets = next_in_span(poses, filtered.spans)
        target_widths = next_in_span(widths, filtered.spans)
        T_base_cam = np.asarray(meta.T_base_camera, dtype=np.float64) if meta.T_base_camera is not None else None
        built = build_actions(targets, target_widths, T_base_cam)  # action_cam (+ action_base with extrinsics)
        columns: dict[str, np.ndarray] = {
            "frame_index": gripper["frame_index"],
            "kept": keep,
            "segment": segment,
            "filled": filtered.filled,
            "rejected": filtered.rejected,
            "pose": poses,
            "width": widths,
            "state": pose_to_action(poses, widths).astype(np.float32),
            **built,
            "phase": phase,
            "recovery_eligible": eligible,
        }
        artifacts.write_table(ctx.output / artifacts.ACTIONS_TABLE, columns)
        ctx.count("kept_frames", int(keep.sum()))
        ctx.count("recovery_eligible", int(eligible.sum()))
