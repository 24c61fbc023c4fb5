"""Retargeting: from 3D hand landmarks to smooth gripper actions, phases and recovery-eligible flags.

The chain, one module per step (each a pure function with a typed config a recipe fills):

    refine_tips                    hidden fingertips: opening axis fused with a per-episode palm-frame model
    gripper_frame_from_landmarks   landmarks (T, 21, 3) -> T_cam_gripper, raw width, valid, flags
    episode_gripper_frames         both of the above over one episode (what the frames stage runs)
    map_width                      raw thumb-index distance -> gripper width
    filter_trajectory              flips, outliers, gaps, spans, SE(3) smoothing
    segment_phases                 width + speed -> phase codes (0 approach ... 4 retreat)
    apply_phase_override           per-episode `phases.json` corrections
    recovery_eligible              frames the augmentation may perturb
    build_actions                  10-D float32 actions in the camera / robot base frame
"""

from ved_data.retarget.actions import build_actions, trim_to_tracked
from ved_data.retarget.filtering import FilterConfig, FilteredTrajectory, filter_trajectory
from ved_data.retarget.gripper_frame import (
    FrameFlag,
    GripperFrameConfig,
    GripperFrames,
    episode_gripper_frames,
    gripper_frame_from_landmarks,
)
from ved_data.retarget.opening_axis import OpeningAxisConfig, refine_tips
from ved_data.retarget.phases import (
    PHASE_OVERRIDE_FILENAME,
    Phase,
    PhaseConfig,
    PhaseOverride,
    apply_phase_override,
    load_phase_override,
    recovery_eligible,
    segment_phases,
)
from ved_data.retarget.width_map import WidthMapConfig, is_closed, map_width

__all__ = [
    "PHASE_OVERRIDE_FILENAME",
    "FilterConfig",
    "FilteredTrajectory",
    "FrameFlag",
    "GripperFrameConfig",
    "GripperFrames",
    "OpeningAxisConfig",
    "Phase",
    "PhaseConfig",
    "PhaseOverride",
    "WidthMapConfig",
    "apply_phase_override",
    "build_actions",
    "episode_gripper_frames",
    "filter_trajectory",
    "gripper_frame_from_landmarks",
    "is_closed",
    "load_phase_override",
    "map_width",
    "recovery_eligible",
    "refine_tips",
    "segment_phases",
    "trim_to_tracked",
]
