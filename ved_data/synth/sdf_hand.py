"""Smooth-union signed distance field of a posed hand and forearm.

Why an SDF and not meshes: MediaPipe misses about half of the hands drawn as separate primitive
meshes but finds 90–100 % of the same skeletons once the primitives are blended with a smooth
minimum (measured, see shared/notes/synthetic-hand-bench.md). The blending recipe used here:

- palm capsules and the thumb metacarpal: quadratic smooth-min with k = 12 mm,
- forearm (tapered capsule, radius 26 → 34 mm) joined to the palm with k = 20 mm,
- segments within one finger with k = 4 mm,
- each finger blended with the palm only (k = 7 mm), a hard min between fingers so that they
  do not web together,
- palm and forearm flattened to 0.75 along the palm normal.

Distances are in metres; the field is a conservative bound (|∇| ≤ 1 up to the small taper of the
forearm), so sphere tracing with a step scale slightly below 1 never tunnels through.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ved_data.synth.skeleton import FINGER_KEYPOINTS, LONG_FINGERS, MM, HandSkeleton

logger = logging.getLogger(__name__)

K_PALM = 12 * MM
K_FOREARM = 20 * MM
K_FINGER_SEGMENTS = 4 * MM
K_FINGER_TO_PALM = 7 * MM
FLATTEN = 0.75
"""Scale of palm and forearm along the palm normal."""
FOREARM_START_OFFSET = 6 * MM
"""The forearm capsule starts this far distal of the wrist keypoint, inside the palm's base."""
PALM_BASE_TOWARDS_MCP = 0.2
PALM_BASE_SPREAD = 0.25
"""Where the palm capsules start: wrist + 0.2·(MCP − wrist) + 0.25·(MCP − middle MCP)."""
TRANSVERSE_PALM_RADIUS = 14 * MM
MAX_SMOOTH_BULGE = (K_PALM + K_FOREARM + K_FINGER_TO_PALM) / 4.0
"""Upper bound on how far smooth blending grows the surface beyond the plain primitives."""


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Quadratic polynomial smooth minimum (Inigo Quilez): equals min(a, b) when |a − b| ≥ k."""
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * (k * 0.25)


@dataclass(frozen=True)
class CapsuleSet:
    """Tapered capsules a→b with radii ra→rb, all (S, 3) / (S,), in one coordinate space."""

    a: np.ndarray
    b: np.ndarray
    ra: np.ndarray
    rb: np.ndarray

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N, S) approximate distance from (N, 3) points to each capsule's surface.

        Written with matrix products instead of (N, S, 3) temporaries because this is the
        inner loop of sphere tracing.
        """
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {points.shape}")
        ba = self.b - self.a
        baba = np.einsum("ij,ij->i", ba, ba)
        pa_ba = points @ ba.T - np.einsum("ij,ij->i", self.a, ba)
        pa_pa = (
            np.einsum("ij,ij->i", points, points)[:, None]
            - 2.0 * (points @ self.a.T)
            + np.einsum("ij,ij->i", self.a, self.a)
        )
        h = np.clip(pa_ba / baba, 0.0, 1.0)
        d2 = pa_pa - h * (2.0 * pa_ba - h * baba)
        return np.sqrt(np.maximum(d2, 0.0)) - (self.ra + (self.rb - self.ra) * h)


@dataclass(frozen=True)
class FlattenedGroup:
    """Capsules flattened by FLATTEN along `normal` about the plane through `origin`."""

    capsules: CapsuleSet
    origin: np.ndarray
    normal: np.ndarray

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N, S): evaluate in the un-flattened space and scale back (a conservative bound)."""
        offset = (points - self.origin) @ self.normal
        stretched = points + np.outer(offset * (1.0 / FLATTEN - 1.0), self.normal)
        return FLATTEN * self.capsules.distance(stretched)


@dataclass(frozen=True, eq=False)
class HandSDF:
    """The blended hand + forearm field for one posed skeleton (all in the skeleton's frame).

    Primitive layout: `palm` = palm capsules (flattened); `forearm` = one tapered capsule
    (flattened about its own axis); `round` = thumb metacarpal first, then the finger segments
    listed in `finger_slices` (thumb proximal+distal, index, middle, ring, pinky).
    """

    palm: FlattenedGroup
    forearm: FlattenedGroup
    round: CapsuleSet
    finger_slices: tuple[slice, ...]

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N,) signed distance (m) at (N, 3) points; negative inside the hand.

        Evaluated in float32 about the field's own centre (half the memory traffic of float64,
        and centring keeps the expanded squared distances accurate to well under 1 µm).
        """
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {points.shape}")
        palm_g, forearm_g, round_set = self._centred
        local = (points - self.centre).astype(np.float32)
        palm_d = palm_g.distance(local)
        round_d = round_set.distance(local)
        palm = round_d[:, 0]
        for j in range(palm_d.shape[1]):
            palm = smooth_min(palm, palm_d[:, j], K_PALM)
        body = smooth_min(palm, forearm_g.distance(local)[:, 0], K_FOREARM)
        result = None
        for sl in self.finger_slices:
            seg = round_d[:, sl]
            finger = seg[:, 0]
            for j in range(1, seg.shape[1]):
                finger = smooth_min(finger, seg[:, j], K_FINGER_SEGMENTS)
            blended = smooth_min(body, finger, K_FINGER_TO_PALM)
            result = blended if result is None else np.minimum(result, blended)
        return result.astype(np.float64)

    def finger_distance(self, points: np.ndarray, finger: int) -> np.ndarray:
        """(N,) field of one finger alone (0 thumb, 1 index, ... 4 pinky): its phalanges blended
        with each other only. Used to find a fingertip's own visible surface."""
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {points.shape}")
        seg = self._centred[2].distance((points - self.centre).astype(np.float32))[:, self.finger_slices[finger]]
        result = seg[:, 0]
        for j in range(1, seg.shape[1]):
            result = smooth_min(result, seg[:, j], K_FINGER_SEGMENTS)
        return result.astype(np.float64)

    @cached_property
    def centre(self) -> np.ndarray:
        """(3,) a point near the hand, the origin of the float32 evaluation."""
        return self.palm.origin.copy()

    @cached_property
    def _centred(self) -> tuple["FlattenedGroup", "FlattenedGroup", "CapsuleSet"]:
        """The three primitive groups shifted to `centre`, in float32."""
        c = self.centre

        def shift(cs: CapsuleSet) -> CapsuleSet:
            return CapsuleSet(*(x.astype(np.float32) for x in (cs.a - c, cs.b - c, cs.ra, cs.rb)))

        def shift_group(g: FlattenedGroup) -> FlattenedGroup:
            return FlattenedGroup(shift(g.capsules), (g.origin - c).astype(np.float32), g.normal.astype(np.float32))

        return shift_group(self.palm), shift_group(self.forearm), shift(self.round)

    def primitives(self) -> CapsuleSet:
        """All capsules un-flattened (a superset of the surface, before smooth blending)."""
        sets = [self.palm.capsules, self.forearm.capsules, self.round]
        return CapsuleSet(*(np.concatenate([getattr(s, f) for s in sets]) for f in ("a", "b", "ra", "rb")))

    def normals(self, points: np.ndarray, step: float = 0.4 * MM) -> np.ndarray:
        """(N, 3) unit outward normals from a tetrahedral finite difference of the field."""
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got {points.shape}")
        offsets = np.array([[1, -1, -1], [-1, -1, 1], [-1, 1, -1], [1, 1, 1]], dtype=float)
        n = len(points)
        samples = (points[None, :, :] + step * offsets[:, None, :]).reshape(-1, 3)
        values = self(samples).reshape(4, n)
        grad = np.einsum("kn,kj->nj", values, offsets)
        return grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)


def build_hand_sdf(skeleton: HandSkeleton) -> HandSDF:
    """Assemble the capsules of the hand field from a posed skeleton (any frame)."""
    kp = skeleton.keypoints
    if kp.shape != (21, 3):
        raise ValueError(f"skeleton keypoints must be (21, 3), got {kp.shape}")
    shape = skeleton.shape
    wrist = kp[0]
    mcps = kp[[5, 9, 13, 17]]
    middle_mcp = kp[9]
    bases = wrist + PALM_BASE_TOWARDS_MCP * (mcps - wrist) + PALM_BASE_SPREAD * (mcps - middle_mcp)
    palm_a = np.concatenate([bases, kp[[5]]])
    palm_b = np.concatenate([mcps, kp[[17]]])
    palm_r = np.array([shape.palm_radius] * 4 + [TRANSVERSE_PALM_RADIUS])
    palm = FlattenedGroup(CapsuleSet(palm_a, palm_b, palm_r, palm_r), wrist, skeleton.palm_normal)

    fdir = skeleton.forearm_dir
    fa = wrist - fdir * FOREARM_START_OFFSET
    fb = wrist + fdir * shape.forearm_length
    f_normal = skeleton.palm_normal - np.dot(skeleton.palm_normal, fdir) * fdir
    forearm = FlattenedGroup(
        CapsuleSet(fa[None], fb[None], np.array([shape.forearm_radius_wrist]),
                   np.array([shape.forearm_radius_elbow])),
        wrist,
        f_normal / np.linalg.norm(f_normal),
    )

    a_list, b_list, r_list, slices = [], [], [], []
    thumb = FINGER_KEYPOINTS["thumb"]
    a_list.append(kp[thumb[0]])
    b_list.append(kp[thumb[1]])
    r_list.append(shape.segment_radii["thumb"][0])
    for name in ("thumb",) + LONG_FINGERS:
        ids = FINGER_KEYPOINTS[name]
        radii = shape.segment_radii[name]
        joints = [(0, 1), (1, 2), (2, 3)] if name != "thumb" else [(1, 2), (2, 3)]
        start = len(a_list)
        for i, j in joints:
            r = radii[i]
            a, b = kp[ids[i]], kp[ids[j]]
            if j == 3:  # the tip keypoint is the finger's end: pull the capsule end in by r
                bone = (b - a) / np.linalg.norm(b - a)
                b = b - bone * r
            a_list.append(a)
            b_list.append(b)
            r_list.append(r)
        slices.append(slice(start, len(a_list)))
    r_arr = np.array(r_list)
    round_set = CapsuleSet(np.stack(a_list), np.stack(b_list), r_arr, r_arr)
    return HandSDF(palm, forearm, round_set, tuple(slices))
