"""Deterministic synthetic RGB-D hand demonstrations with exact ground truth.

No real RGB-D recording of a hand doing a tabletop task is available, so the bundled example
capture and the accuracy benchmarks render one: a smooth-union SDF hand (which MediaPipe
detects) sphere-traced over a textured tabletop, grasping and moving an object.

    config = SynthEpisodeConfig(seed=0, n_frames=36)
    episode = render_episode(config)
    write_episode(episode, Path("raw/episode_000"))

Hard conditions of real captures (a forearm not depth-connected to the hand, a small held
object, overexposed skin, invalid/flying depth on the arm's silhouette, an arm entering from the
border) are switched on per episode with `SynthEpisodeConfig(conditions=Conditions(...))`; see
synth/conditions.py. `write_static_camera_episode` writes a small cached static-camera episode
for tests (synth/static_camera.py); `write_two_camera_episode` the same scene seen by a second camera too
(synth/multiview.py; `render_episode(config, T_ref_view=T)` renders any other pose).
"""

from ved_data.synth.conditions import CONDITION_NAMES, Conditions
from ved_data.synth.depth_noise import D415NoiseModel, apply_depth_noise
from ved_data.synth.episode import (
    PHASE_NAMES,
    SynthEpisode,
    SynthEpisodeConfig,
    gripper_frame,
    render_episode,
)
from ved_data.geometry.camera import CameraIntrinsics
from ved_data.synth.skeleton import HandPose, HandShape, pose_hand
from ved_data.synth.static_camera import static_camera_config, write_static_camera_episode
from ved_data.synth.writer import generate_dataset, load_masks, load_pixel_truth, write_episode

__all__ = [
    "CONDITION_NAMES",
    "CameraIntrinsics",
    "Conditions",
    "D415NoiseModel",
    "HandPose",
    "HandShape",
    "PHASE_NAMES",
    "SynthEpisode",
    "SynthEpisodeConfig",
    "apply_depth_noise",
    "generate_dataset",
    "gripper_frame",
    "load_masks",
    "load_pixel_truth",
    "pose_hand",
    "render_episode",
    "static_camera_config",
    "write_episode",
    "write_static_camera_episode",
]
