"""Rotation and rigid-pose utilities shared by retargeting, the CER and the augmentation.

Why one module: every stage that touches gripper poses needs the same conversions (6-D
representation for actions, quaternions for interpolation and averaging, axis-angle for
log/exp maps on SO(3)), and subtle differences between copies (column vs row 6-D, quaternion
sign, w-first vs w-last) silently corrupt datasets. All functions are pure, float64, and
vectorized over any leading dims `(*)`; each checks its input shape on its first line.

Conventions (docs/conventions.md):
- quaternions are `(w, x, y, z)`, unit norm; `matrix_to_quat` returns the `w >= 0` half;
- the 6-D representation is the first two *columns* of R, column 0 then column 1 (RISE);
- the 10-D action is `[x, y, z, r00, r10, r20, r01, r11, r21, width]`, float32;
- poses are 4x4 homogeneous `T_<to>_<from>`.

Example:
    >>> import numpy as np
    >>> R = axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2]))
    >>> bool(np.allclose(rotation_from_6d(rotation_to_6d(R)), R))
    True
"""

from __future__ import annotations

import numpy as np

# Below this rotation angle (rad), closed forms with sin(theta)/theta switch to Taylor series.
SMALL_ANGLE_RAD = 1e-8
# Below this quaternion dot product gap from 1, slerp falls back to normalized lerp.
SLERP_LINEAR_DOT = 1.0 - 1e-9
# Norm below which a 6-D column is considered degenerate (cannot be normalized).
MIN_COLUMN_NORM = 1e-12


def _check_tail(array: np.ndarray, tail: tuple[int, ...], name: str) -> np.ndarray:
    """Return `array` as float64 after checking that its trailing dims equal `tail`."""
    array = np.asarray(array, dtype=np.float64)
    if array.ndim < len(tail) or tuple(array.shape[array.ndim - len(tail):]) != tail:
        expected = "(*, " + ", ".join(str(d) for d in tail) + ")"
        raise ValueError(f"{name}: expected shape {expected}, got {array.shape}")
    return array


def _normalize(vectors: np.ndarray) -> np.ndarray:
    """Normalize along the last axis; zero vectors stay zero (callers guard degeneracy)."""
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return vectors / np.maximum(norm, MIN_COLUMN_NORM)


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices `(*, 3, 3)` of vectors `(*, 3)`."""
    zero = np.zeros(v.shape[:-1])
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [
            np.stack([zero, -z, y], axis=-1),
            np.stack([z, zero, -x], axis=-1),
            np.stack([-y, x, zero], axis=-1),
        ],
        axis=-2,
    )


# --------------------------------------------------------------------------- 6-D representation


def rotation_to_6d(R: np.ndarray) -> np.ndarray:
    """First two columns of R, column 0 then column 1: `(*, 3, 3) -> (*, 6)`.

    This is the continuous 6-D representation RISE regresses; see docs/conventions.md.
    """
    R = _check_tail(R, (3, 3), "rotation_to_6d R")
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def rotation_from_6d(x: np.ndarray) -> np.ndarray:
    """Rotation matrices `(*, 3, 3)` from 6-D vectors `(*, 6)` by Gram-Schmidt.

    Column 0 is the normalized first half; column 1 the second half made orthogonal to it and
    normalized; column 2 their cross product (so det = +1). Exact inverse of `rotation_to_6d`
    on rotation matrices; a projection onto SO(3) for noisy network outputs.
    """
    x = _check_tail(x, (6,), "rotation_from_6d x")
    b1 = _normalize(x[..., 0:3])
    a2 = x[..., 3:6]
    b2 = _normalize(a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


# --------------------------------------------------------------------------- quaternions


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions `(*, 4)` (w, x, y, z; w >= 0) from rotation matrices `(*, 3, 3)`.

    Shepperd's method: of the four algebraically equivalent formulas, use the one whose pivot
    (4w², 4x², 4y² or 4z²) is largest, which keeps the square root and division well
    conditioned for every rotation, including angles near pi.
    """
    R = _check_tail(R, (3, 3), "matrix_to_quat R")
    r00, r11, r22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    r01, r02, r10, r12, r20, r21 = (
        R[..., 0, 1], R[..., 0, 2], R[..., 1, 0], R[..., 1, 2], R[..., 2, 0], R[..., 2, 1]
    )
    pivots = np.stack(
        [1 + r00 + r11 + r22, 1 + r00 - r11 - r22, 1 - r00 + r11 - r22, 1 - r00 - r11 + r22],
        axis=-1,
    )
    # Each candidate is 4 * q * q_pivot; dividing by 2*sqrt(pivot) = 4*|q_pivot| gives q.
    candidates = np.stack(
        [
            np.stack([pivots[..., 0], r21 - r12, r02 - r20, r10 - r01], axis=-1),
            np.stack([r21 - r12, pivots[..., 1], r01 + r10, r02 + r20], axis=-1),
            np.stack([r02 - r20, r01 + r10, pivots[..., 2], r12 + r21], axis=-1),
            np.stack([r10 - r01, r02 + r20, r12 + r21, pivots[..., 3]], axis=-1),
        ],
        axis=-2,
    )
    best = np.argmax(pivots, axis=-1)
    chosen = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    pivot = np.take_along_axis(pivots, best[..., None], axis=-1)
    q = chosen / (2.0 * np.sqrt(np.maximum(pivot, MIN_COLUMN_NORM)))
    q = _normalize(q)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices `(*, 3, 3)` from quaternions `(*, 4)` (w, x, y, z; normalized first)."""
    q = _check_tail(q, (4,), "quat_to_matrix q")
    w, x, y, z = np.moveaxis(_normalize(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def quat_multiply(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Hamilton product `q1 ⊗ q2` of quaternions `(*, 4)` (w, x, y, z); broadcasts."""
    q1 = _check_tail(q1, (4,), "quat_multiply q1")
    q2 = _check_tail(q2, (4,), "quat_multiply q2")
    w1, x1, y1, z1 = np.moveaxis(q1, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(q2, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def quat_make_continuous(q: np.ndarray) -> np.ndarray:
    """Flip quaternion signs `(T, 4)` so consecutive ones have a non-negative dot product.

    q and -q are the same rotation; averaging, filtering or interpolating a sequence needs them
    on one hemisphere. The first finite quaternion keeps its sign; rows containing NaN are
    returned unchanged and skipped (the next finite row is compared with the last finite one).
    """
    q = _check_tail(q, (4,), "quat_make_continuous q")
    if q.ndim != 2:
        raise ValueError(f"quat_make_continuous q: expected shape (T, 4), got {q.shape}")
    out = q.copy()
    finite = np.flatnonzero(np.all(np.isfinite(q), axis=-1))
    if finite.size < 2:
        return out
    seq = q[finite]
    step_sign = np.where(np.sum(seq[1:] * seq[:-1], axis=-1) < 0, -1.0, 1.0)
    sign = np.concatenate([[1.0], np.cumprod(step_sign)])
    out[finite] = seq * sign[:, None]
    return out


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical linear interpolation between quaternions `(*, 4)` at fractions `t` `(*,)`.

    Takes the shorter arc (flips q1 when q0·q1 < 0); returns unit quaternions `(*, 4)` with
    `slerp(q0, q1, 0) = q0` and `slerp(q0, q1, 1) = ±q1`. Falls back to normalized linear
    interpolation when the quaternions are nearly equal, where slerp's formula is 0/0.
    """
    q0 = _normalize(_check_tail(q0, (4,), "slerp q0"))
    q1 = _normalize(_check_tail(q1, (4,), "slerp q1"))
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = dot > SLERP_LINEAR_DOT
    safe_sin = np.where(near, 1.0, sin_theta)
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe_sin)
    w1 = np.where(near, t, np.sin(t * theta) / safe_sin)
    return _normalize(w0 * q0 + w1 * q1)


# --------------------------------------------------------------------------- axis-angle / distances


def axis_angle_to_matrix(v: np.ndarray) -> np.ndarray:
    """Rotation matrices `(*, 3, 3)` from rotation vectors `(*, 3)` (axis * angle, radians).

    Rodrigues' formula, with Taylor series of sin(θ)/θ and (1 - cos θ)/θ² near θ = 0 so the
    exponential map is smooth (and exact to float precision) at the identity.
    """
    v = _check_tail(v, (3,), "axis_angle_to_matrix v")
    theta = np.linalg.norm(v, axis=-1)[..., None, None]
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    theta2 = theta * theta
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    K = _skew(v)
    return np.eye(3) + a * K + b * (K @ K)


def quat_to_axis_angle(q: np.ndarray) -> np.ndarray:
    """Rotation vectors `(*, 3)` (angle in [0, pi]) from quaternions `(*, 4)` (w, x, y, z)."""
    q = _normalize(_check_tail(q, (4,), "quat_to_axis_angle q"))
    q = np.where(q[..., :1] < 0, -q, q)
    xyz = q[..., 1:]
    n = np.linalg.norm(xyz, axis=-1, keepdims=True)
    w = q[..., :1]
    angle = 2.0 * np.arctan2(n, w)
    small = n < SMALL_ANGLE_RAD
    factor = np.where(small, 2.0 / np.maximum(w, MIN_COLUMN_NORM), angle / np.where(small, 1.0, n))
    return xyz * factor


def axis_angle_to_quat(v: np.ndarray) -> np.ndarray:
    """Unit quaternions `(*, 4)` (w, x, y, z) from rotation vectors `(*, 3)`."""
    v = _check_tail(v, (3,), "axis_angle_to_quat v")
    theta = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * theta
    small = theta < 1e-4
    scale = np.where(small, 0.5 - theta * theta / 48.0, np.sin(half) / np.where(small, 1.0, theta))
    return np.concatenate([np.cos(half), v * scale], axis=-1)


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """Rotation vectors `(*, 3)` (the SO(3) log map, angle in [0, pi]) from matrices `(*, 3, 3)`.

    Goes through Shepperd's quaternion, which stays accurate near pi where the classic
    `(R - R^T) / (2 sin θ)` formula breaks down.
    """
    R = _check_tail(R, (3, 3), "matrix_to_axis_angle R")
    return quat_to_axis_angle(matrix_to_quat(R))


def geodesic_angle(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Geodesic distance on SO(3), radians in [0, pi]: the angle of `R1^T R2`; `(*, 3, 3) -> (*,)`.

    Uses atan2(sin θ, cos θ) from the antisymmetric part and the (clipped) trace, which is
    accurate near 0 and near pi, unlike arccos of the trace alone (error ~1e-8 rad at 0).
    """
    R1 = _check_tail(R1, (3, 3), "geodesic_angle R1")
    R2 = _check_tail(R2, (3, 3), "geodesic_angle R2")
    R = np.swapaxes(R1, -1, -2) @ R2
    cos_theta = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    vee = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    sin_theta = np.clip(0.5 * np.linalg.norm(vee, axis=-1), 0.0, 1.0)
    return np.arctan2(sin_theta, cos_theta)


# --------------------------------------------------------------------------- poses and actions


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Homogeneous poses `(*, 4, 4)` from rotations `(*, 3, 3)` and translations `(*, 3)`."""
    R = _check_tail(R, (3, 3), "make_pose R")
    t = _check_tail(t, (3,), "make_pose t")
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(batch + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid poses `(*, 4, 4)`: `T_a_b -> T_b_a`, using R^T (no general inverse)."""
    T = _check_tail(T, (4, 4), "invert_pose T")
    R_inv = np.swapaxes(T[..., :3, :3], -1, -2)
    t_inv = -(R_inv @ T[..., :3, 3:4])[..., 0]
    return make_pose(R_inv, t_inv)


def pose_to_action(T: np.ndarray, width: np.ndarray) -> np.ndarray:
    """10-D float32 actions `(*, 10)` from poses `(*, 4, 4)` and widths `(*,)`.

    Layout (docs/conventions.md): `[x, y, z, r00, r10, r20, r01, r11, r21, width]` — the
    gripper origin, the first two columns of R, then the gripper width.
    """
    T = _check_tail(T, (4, 4), "pose_to_action T")
    width = np.asarray(width, dtype=np.float64)
    if width.shape != T.shape[:-2]:
        raise ValueError(f"pose_to_action width: expected shape {T.shape[:-2]}, got {width.shape}")
    action = np.concatenate(
        [T[..., :3, 3], rotation_to_6d(T[..., :3, :3]), width[..., None]], axis=-1
    )
    return action.astype(np.float32)


def action_to_pose(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses `(*, 4, 4)` (float64, rotation re-orthonormalized) and widths `(*,)` from `(*, 10)`."""
    a = _check_tail(a, (10,), "action_to_pose a")
    return make_pose(rotation_from_6d(a[..., 3:9]), a[..., 0:3]), a[..., 9].copy()
