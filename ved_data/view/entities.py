"""Entity paths, colours and drawing constants shared by every ved-data recording.

One place for the layout of a recording, so the episode view, the dataset view, the blueprint and
the tests agree on where things live. Everything 3D is in the camera frame (docs/conventions.md,
OpenCV: x right, y down, z forward), so `world` *is* the camera frame, declared RDF, and the
pinhole sits at its origin: 2D overlays and 3D points line up without any extra transform.
"""

from __future__ import annotations

import numpy as np

FRAME_TIMELINE = "frame"  # sequence: the raw frame index (or the dataset's frame_index)
TIME_TIMELINE = "time"  # duration, seconds: the capture timestamps

WORLD = "world"
CAMERA = "world/camera"  # the pinhole; its 2D children are in pixels
RGB = f"{CAMERA}/rgb"
DEPTH = f"{CAMERA}/depth"
MASK_CLASSES = f"{CAMERA}/mask"  # the annotation context (class 1 = embodiment) for the mask below
MASK = f"{MASK_CLASSES}/embodiment"
LANDMARKS_2D = f"{CAMERA}/landmarks"
SKELETON_2D = f"{CAMERA}/skeleton"
LANDMARKS_3D = "world/hand/landmarks"
SKELETON_3D = "world/hand/skeleton"
GRIPPER_FRAME = "world/gripper_frame"
GRIPPER_LABEL = f"{GRIPPER_FRAME}/origin"
CER_POSE = "world/cer_pose"  # the filtered pose the CER is placed at (dataset view: `cer.pose`)
TRAJECTORY_RAW = "world/trajectory/raw"
TRAJECTORY_FILTERED = "world/trajectory/filtered"
ACTION_CHUNK = "world/action_chunk"
SCENE_CLOUD = "world/cloud/scene"
EMBODIMENT_CLOUD = "world/cloud/embodiment"
CER_CLOUD = "world/cloud/cer"
WORKSPACE_BOX = "world/workspace"
CANONICAL_VIEW = "views/canonical"  # the canonical RGB view (embodiment filled, CER drawn)
PLOTS = "plots"
PHASE_PLOT = "plots/phase"
RECOVERY_PLOT = "plots/recovery_eligible"
WIDTH_PLOTS = "plots/width"
WIDTH_RAW_PLOT = "plots/width/raw"
WIDTH_FILTERED_PLOT = "plots/width/filtered"
EVENTS = "log/events"

# RGB colours (uint8). The CER is black in the data; the viewer's background is dark, so it is
# drawn in a highlight colour here.
CER_COLOR = (255, 0, 255)
EMBODIMENT_COLOR = (255, 70, 40)
MASK_RGBA = (255, 40, 40, 255)
MASK_OPACITY = 0.45
LANDMARK_COLOR = (60, 255, 120)
SKELETON_COLOR = (255, 220, 40)
TRAJECTORY_RAW_COLOR = (255, 150, 0)
TRAJECTORY_FILTERED_COLOR = (0, 200, 255)
ACTION_CHUNK_COLOR = (255, 255, 255)
WORKSPACE_COLOR = (120, 120, 255)
PHASE_COLOR = (255, 190, 0)
RECOVERY_COLOR = (0, 210, 120)

# 2D draw order under the pinhole (higher is drawn on top): image, mask, skeleton, landmarks.
IMAGE_DRAW_ORDER = 0.0
MASK_DRAW_ORDER = 1.0
SKELETON_DRAW_ORDER = 2.0
LANDMARK_DRAW_ORDER = 3.0

MASK_CLASS_ID = 1  # SegmentationImage class of the embodiment pixels (0 = background)
GRIPPER_AXIS_LENGTH_M = 0.05
CER_POSE_AXIS_LENGTH_M = 0.03
LANDMARK_RADIUS_PX = 3.0
LANDMARK_RADIUS_M = 0.004
LINE_RADIUS_M = 0.002
CLOUD_POINT_RADIUS_M = 0.002
EMBODIMENT_POINT_RADIUS_M = 0.0015  # thinner than the CER, which sits inside the hand's points
CER_POINT_RADIUS_M = 0.003
CHUNK_LENGTH = 20  # the action chunk a policy predicts (README: 20 steps)
JPEG_QUALITY = 90  # colour frames are stored JPEG-compressed: ~10× smaller recordings

# MediaPipe hand topology (landmark order of docs/conventions.md) as 6 strips covering all
# 21 connections: thumb, index and pinky from the wrist, middle and ring from their MCP,
# and the knuckle line across the palm.
HAND_STRIPS: tuple[tuple[int, ...], ...] = (
    (0, 1, 2, 3, 4),
    (0, 5, 6, 7, 8),
    (9, 10, 11, 12),
    (13, 14, 15, 16),
    (0, 17, 18, 19, 20),
    (5, 9, 13, 17),
)


def hand_strips(landmarks: np.ndarray) -> list[np.ndarray]:
    """The hand skeleton as line strips.

    Args:
        landmarks: (21, D) landmarks, D = 2 (pixels) or 3 (metres).

    Returns:
        one (len(strip), D) array per strip of `HAND_STRIPS`.
    """
    if landmarks.ndim != 2 or landmarks.shape[0] != 21:
        raise ValueError(f"landmarks must be (21, D), got {landmarks.shape}")
    return [landmarks[list(strip)] for strip in HAND_STRIPS]


def to_rgb8(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) float colours in [0, 1] → (N, 3) uint8 (what the viewer stores compactly)."""
    if rgb.ndim != 2 or rgb.shape[1] != 3:
        raise ValueError(f"colours must be (N, 3), got {rgb.shape}")
    return np.clip(np.rint(np.asarray(rgb, dtype=np.float32) * 255.0), 0, 255).astype(np.uint8)
