"""Kinematic hand skeleton: 21 keypoints in MediaPipe order from a few pose parameters.

Why a hand-made skeleton: the synthetic benchmark needs exact ground truth for every joint and
fingertip, and a pinch whose aperture the episode script can set so that the fingertips land
on the faces of the grasped object. A forward-kinematics chain per finger gives both cheaply.

Hand frame (right hand; a left hand is its mirror image in x):
- origin at the wrist keypoint (0),
- +y distal (wrist towards the middle-finger MCP),
- +z palmar (out of the palm),
- +x = y × z, so (x, y, z) is right-handed; x points to the thumb side of a right hand.

Keypoints (MediaPipe order): 0 wrist; 1–4 thumb CMC, MCP, IP, TIP; 5–8 index MCP, PIP, DIP, TIP;
9–12 middle; 13–16 ring; 17–20 pinky. Fingertip keypoints sit at the very end of the finger (on
the surface, where MediaPipe's annotation puts them); every other keypoint is a joint centre
inside the finger, 6–13 mm behind the visible surface.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

logger = logging.getLogger(__name__)

N_KEYPOINTS = 21
WRIST = 0
THUMB_TIP = 4
INDEX_TIP = 8
PALM_CENTRE_KEYPOINTS = (0, 5, 9, 13, 17)
"""Keypoints whose mean is the palm centre `c` of docs/conventions.md."""

FINGER_KEYPOINTS: dict[str, tuple[int, int, int, int]] = {
    "thumb": (1, 2, 3, 4),
    "index": (5, 6, 7, 8),
    "middle": (9, 10, 11, 12),
    "ring": (13, 14, 15, 16),
    "pinky": (17, 18, 19, 20),
}
LONG_FINGERS = ("index", "middle", "ring", "pinky")

MM = 1e-3


@dataclass(frozen=True)
class HandShape:
    """Bone lengths and segment radii of one adult hand (metres), right-hand layout.

    Defaults are a mid-sized adult hand (wrist crease to middle tip ≈ 190 mm).
    """

    mcp_positions: dict[str, tuple[float, float, float]] = field(
        default_factory=lambda: {
            "index": (23 * MM, 90 * MM, 0.0),
            "middle": (3 * MM, 94 * MM, 0.0),
            "ring": (-15 * MM, 88 * MM, 0.0),
            "pinky": (-31 * MM, 77 * MM, 0.0),
        }
    )
    """MCP joint centres in the hand frame."""
    fan_angles: dict[str, float] = field(
        default_factory=lambda: {"index": -0.10, "middle": 0.0, "ring": 0.09, "pinky": 0.20}
    )
    """Rest rotation of each finger about the palm normal (rad; negative fans towards the thumb)."""
    segment_lengths: dict[str, tuple[float, float, float]] = field(
        default_factory=lambda: {
            "thumb": (44 * MM, 33 * MM, 29 * MM),
            "index": (41 * MM, 25 * MM, 22 * MM),
            "middle": (46 * MM, 29 * MM, 23 * MM),
            "ring": (43 * MM, 27 * MM, 22 * MM),
            "pinky": (34 * MM, 20 * MM, 20 * MM),
        }
    )
    """Joint-to-joint lengths along each finger; the last one runs to the fingertip's end."""
    segment_radii: dict[str, tuple[float, float, float]] = field(
        default_factory=lambda: {
            "thumb": (13 * MM, 10.5 * MM, 9.5 * MM),
            "index": (9.5 * MM, 8.5 * MM, 7.5 * MM),
            "middle": (10 * MM, 9 * MM, 8 * MM),
            "ring": (9.5 * MM, 8.5 * MM, 7.5 * MM),
            "pinky": (8.5 * MM, 7.5 * MM, 6.5 * MM),
        }
    )
    """Capsule radius of each finger segment (the thumb's first one is its metacarpal)."""
    thumb_cmc: tuple[float, float, float] = (19 * MM, 24 * MM, 9 * MM)
    """Thumb CMC (keypoint 1) joint centre in the hand frame."""
    palm_radius: float = 16 * MM
    """Radius of the palm capsules before flattening."""
    forearm_radius_wrist: float = 26 * MM
    forearm_radius_elbow: float = 34 * MM
    forearm_length: float = 0.42
    """Long enough that the forearm leaves the image, as a real arm does."""


@dataclass(frozen=True)
class HandPose:
    """Articulation of the hand (radians unless said otherwise).

    `pinch_closure` drives the thumb–index pinch: 0 is the relaxed pre-grasp aperture
    (fingertips ≈ 9 cm apart), 1 brings the fingertip pads into contact.
    """

    pinch_closure: float = 0.0
    other_finger_curl: float = 0.45
    """Flexion of middle/ring/pinky, 0 = straight, 1 = fist-like."""
    finger_spread: float = 0.0
    """Extra fan of the long fingers (rad; positive spreads them apart)."""
    wrist_extension: float = 0.30
    """Dorsal bend of the hand relative to the forearm."""
    wrist_deviation: float = 0.0
    """Radial (+) / ulnar (−) bend of the hand relative to the forearm."""


# Joint angles at the two ends of the pinch closure (MCP, PIP, DIP flexion).
INDEX_FLEX_OPEN = np.array([0.25, 0.30, 0.15])
INDEX_FLEX_CLOSED = np.array([0.78, 0.91, 0.50])
# Thumb: direction of the metacarpal in the hand frame, the direction its pad faces, then
# MCP and IP flexion. Tuned so that closure 1 puts the thumb pad on the index pad.
THUMB_DIR_OPEN = np.array([0.78, 0.55, 0.30])
THUMB_DIR_CLOSED = np.array([0.48, 0.82, 0.31])
THUMB_PAD_OPEN = np.array([-0.45, 0.0, 0.89])
THUMB_PAD_CLOSED = np.array([-0.39, 0.42, 0.40])
THUMB_FLEX_OPEN = np.array([0.10, 0.10])
THUMB_FLEX_CLOSED = np.array([0.51, 0.67])
CURL_FLEX_FULL = np.array([1.30, 1.50, 0.90])
"""Flexion of a long finger at curl 1."""


@dataclass(frozen=True)
class HandSkeleton:
    """A posed hand: keypoints plus the few axes the SDF needs, all in one frame.

    keypoints: (21, 3) metres. forearm_dir: (3,) unit vector from the wrist towards the elbow.
    palm_normal: (3,) unit vector, palmar. side: "right" or "left".
    """

    keypoints: np.ndarray
    forearm_dir: np.ndarray
    palm_normal: np.ndarray
    side: str
    shape: HandShape

    def transformed(self, T_to_from: np.ndarray) -> "HandSkeleton":
        """The same skeleton expressed in another frame (T_to_from maps its points there)."""
        if T_to_from.shape != (4, 4):
            raise ValueError(f"T_to_from must be (4, 4), got {T_to_from.shape}")
        R, t = T_to_from[:3, :3], T_to_from[:3, 3]
        return HandSkeleton(
            keypoints=self.keypoints @ R.T + t,
            forearm_dir=R @ self.forearm_dir,
            palm_normal=R @ self.palm_normal,
            side=self.side,
            shape=self.shape,
        )


def rotation_about_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation (3, 3) about a (3,) axis (need not be unit)."""
    if axis.shape != (3,):
        raise ValueError(f"axis must be (3,), got {axis.shape}")
    a = axis / np.linalg.norm(axis)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def _rot_x(angle: float) -> np.ndarray:
    """Flexion about a finger's local x axis: rotates its distal y towards its palmar z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _frame_from_distal_and_pad(distal: np.ndarray, pad: np.ndarray) -> np.ndarray:
    """Finger base rotation (3, 3) with columns (flex axis, distal, pad), right-handed."""
    d = distal / np.linalg.norm(distal)
    n = pad - np.dot(pad, d) * d
    n = n / np.linalg.norm(n)
    return np.stack([np.cross(d, n), d, n], axis=1)


def _chain(base: np.ndarray, R_base: np.ndarray, flex: np.ndarray, lengths) -> np.ndarray:
    """Forward kinematics of one finger: (len(flex) + 1, 3) points from the base joint on."""
    points = [base]
    R = R_base
    p = base
    for angle, length in zip(flex, lengths):
        R = R @ _rot_x(float(angle))
        p = p + R[:, 1] * length
        points.append(p)
    return np.stack(points)


def _slerp_dir(a: np.ndarray, b: np.ndarray, w: float) -> np.ndarray:
    """Normalised linear blend of two directions (enough for the small arcs used here)."""
    v = (1.0 - w) * a / np.linalg.norm(a) + w * b / np.linalg.norm(b)
    return v / np.linalg.norm(v)


def pose_hand(pose: HandPose, side: str = "right", shape: HandShape | None = None) -> HandSkeleton:
    """Forward kinematics of the whole hand in its own hand frame (see module docstring).

    Returns a HandSkeleton with keypoints (21, 3) in metres. A left hand is the right hand
    mirrored in x, so every other module treats both sides alike.
    """
    if side not in ("right", "left"):
        raise ValueError(f"hand side must be 'right' or 'left', got {side!r}")
    shape = shape or HandShape()
    c = float(np.clip(pose.pinch_closure, 0.0, 1.0))
    keypoints = np.zeros((N_KEYPOINTS, 3))

    # Thumb: CMC is keypoint 1; the chain runs metacarpal, proximal, distal.
    thumb_dir = _slerp_dir(THUMB_DIR_OPEN, THUMB_DIR_CLOSED, c)
    thumb_pad = _slerp_dir(THUMB_PAD_OPEN, THUMB_PAD_CLOSED, c)
    thumb_flex = np.concatenate([[0.0], (1 - c) * THUMB_FLEX_OPEN + c * THUMB_FLEX_CLOSED])
    R_thumb = _frame_from_distal_and_pad(thumb_dir, thumb_pad)
    keypoints[list(FINGER_KEYPOINTS["thumb"])] = _chain(
        np.asarray(shape.thumb_cmc), R_thumb, thumb_flex, shape.segment_lengths["thumb"]
    )

    for name in LONG_FINGERS:
        mcp = np.asarray(shape.mcp_positions[name])
        spread = pose.finger_spread * {"index": -1.0, "middle": 0.0, "ring": 0.7, "pinky": 1.4}[name]
        R_base = rotation_about_axis(np.array([0.0, 0.0, 1.0]), shape.fan_angles[name] + spread)
        if name == "index":
            flex = (1 - c) * INDEX_FLEX_OPEN + c * INDEX_FLEX_CLOSED
        else:
            flex = pose.other_finger_curl * CURL_FLEX_FULL
        keypoints[list(FINGER_KEYPOINTS[name])] = _chain(
            mcp, R_base, flex, shape.segment_lengths[name]
        )

    ext, dev = pose.wrist_extension, pose.wrist_deviation
    forearm_dir = np.array([-np.sin(dev), -np.cos(ext) * np.cos(dev), -np.sin(ext)])
    forearm_dir /= np.linalg.norm(forearm_dir)
    palm_normal = np.array([0.0, 0.0, 1.0])
    if side == "left":
        mirror = np.array([-1.0, 1.0, 1.0])
        keypoints = keypoints * mirror
        forearm_dir = forearm_dir * mirror
    return HandSkeleton(keypoints, forearm_dir, palm_normal, side, shape)


def fingertip_cap_centres(skeleton: HandSkeleton) -> np.ndarray:
    """(2, 3) centres of the thumb-tip and index-tip end spheres (tip minus radius along the bone).

    These are where the fingertip pads are; contact with an object happens one radius away.
    """
    out = np.zeros((2, 3))
    for row, name in enumerate(("thumb", "index")):
        dip, tip = skeleton.keypoints[list(FINGER_KEYPOINTS[name][2:])]
        bone = (tip - dip) / np.linalg.norm(tip - dip)
        out[row] = tip - bone * skeleton.shape.segment_radii[name][2]
    return out


def pinch_aperture(pose: HandPose, side: str = "right", shape: HandShape | None = None) -> float:
    """Distance (m) between the thumb-tip and index-tip cap centres for a pose."""
    caps = fingertip_cap_centres(pose_hand(pose, side, shape))
    return float(np.linalg.norm(caps[1] - caps[0]))


def closure_for_aperture(
    aperture: float, base_pose: HandPose, side: str = "right", shape: HandShape | None = None
) -> float:
    """Pinch closure in [0, 1] that puts the fingertip cap centres `aperture` metres apart.

    Bisection on the (monotone) aperture-vs-closure curve; clamps at the ends of the range.
    """
    def gap(c: float) -> float:
        return pinch_aperture(replace(base_pose, pinch_closure=c), side, shape) - aperture

    lo, hi = 0.0, 1.0
    if gap(lo) <= 0.0:
        return lo
    if gap(hi) >= 0.0:
        return hi
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if gap(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
