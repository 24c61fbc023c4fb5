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
from scipy.spatial.transform import Rotation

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


# --------------------------------------------------------------------------- quaternions, axis-angle, distances
#
# The conversions are scipy's `Rotation` (quaternion <-> matrix <-> rotation vector, composition,
# magnitude), wrapped only to keep this module's conventions: (w, x, y, z) order, any leading dims,
# float64, and the shape check on the first line.


def _map(inputs: tuple[np.ndarray, ...], tails: tuple[tuple[int, ...], ...], out_tail: tuple[int, ...], fn) -> np.ndarray:
    """Apply `fn` to the rows of `inputs` (broadcast, flattened to `(N, *tail)`) that are all finite.

    scipy rejects NaN, while a NaN pose marks a missing frame here and must stay NaN; so rows with
    a NaN anywhere come out NaN, and the rest go to scipy in one call.
    """
    lead = np.broadcast_shapes(*(x.shape[: x.ndim - len(t)] for x, t in zip(inputs, tails)))
    flats = [np.broadcast_to(x, (*lead, *t)).reshape((-1, *t)) for x, t in zip(inputs, tails)]
    finite = np.ones(flats[0].shape[0], dtype=bool)
    for flat in flats:
        finite &= np.isfinite(flat).all(axis=tuple(range(1, flat.ndim)))
    out = np.full((flats[0].shape[0], *out_tail), np.nan)
    if finite.any():
        out[finite] = fn(*(flat[finite] for flat in flats))
    return out.reshape((*lead, *out_tail))


def _quat(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(q, scalar_first=True)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions `(*, 4)` (w, x, y, z; w >= 0) from rotation matrices `(*, 3, 3)`."""
    R = _check_tail(R, (3, 3), "matrix_to_quat R")
    return _map((R,), ((3, 3),), (4,), lambda m: Rotation.from_matrix(m).as_quat(canonical=True, scalar_first=True))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices `(*, 3, 3)` from quaternions `(*, 4)` (w, x, y, z; normalized first)."""
    q = _check_tail(q, (4,), "quat_to_matrix q")
    return _map((q,), ((4,),), (3, 3), lambda x: _quat(x).as_matrix())


def quat_multiply(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Hamilton product `q1 ⊗ q2` of unit quaternions `(*, 4)` (w, x, y, z); broadcasts."""
    q1 = _check_tail(q1, (4,), "quat_multiply q1")
    q2 = _check_tail(q2, (4,), "quat_multiply q2")
    return _map((q1, q2), ((4,), (4,)), (4,), lambda a, b: (_quat(a) * _quat(b)).as_quat(scalar_first=True))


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

    Pairwise (scipy's `Slerp` interpolates one key sequence, not many pairs): q0 turned by the
    fraction `t` of the relative rotation q0⁻¹q1, whose rotation vector scipy takes on the shorter
    arc. Returns unit quaternions `(*, 4)` (w >= 0) with `slerp(q0, q1, 0) = ±q0`, `slerp(q0, q1, 1) = ±q1`.
    """
    q0 = _check_tail(q0, (4,), "slerp q0")
    q1 = _check_tail(q1, (4,), "slerp q1")
    t = np.asarray(t, dtype=np.float64)[..., None]

    def turn(a: np.ndarray, b: np.ndarray, fraction: np.ndarray) -> np.ndarray:
        start = _quat(a)
        step = Rotation.from_rotvec(fraction * (start.inv() * _quat(b)).as_rotvec())
        return (start * step).as_quat(canonical=True, scalar_first=True)

    return _map((q0, q1, t), ((4,), (4,), (1,)), (4,), turn)


def axis_angle_to_matrix(v: np.ndarray) -> np.ndarray:
    """Rotation matrices `(*, 3, 3)` from rotation vectors `(*, 3)` (axis * angle, radians)."""
    v = _check_tail(v, (3,), "axis_angle_to_matrix v")
    return _map((v,), ((3,),), (3, 3), lambda x: Rotation.from_rotvec(x).as_matrix())


def quat_to_axis_angle(q: np.ndarray) -> np.ndarray:
    """Rotation vectors `(*, 3)` (angle in [0, pi]) from quaternions `(*, 4)` (w, x, y, z)."""
    q = _check_tail(q, (4,), "quat_to_axis_angle q")
    return _map((q,), ((4,),), (3,), lambda x: _quat(x).as_rotvec())


def axis_angle_to_quat(v: np.ndarray) -> np.ndarray:
    """Unit quaternions `(*, 4)` (w, x, y, z) from rotation vectors `(*, 3)`."""
    v = _check_tail(v, (3,), "axis_angle_to_quat v")
    return _map((v,), ((3,),), (4,), lambda x: Rotation.from_rotvec(x).as_quat(scalar_first=True))


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """Rotation vectors `(*, 3)` (the SO(3) log map, angle in [0, pi]) from matrices `(*, 3, 3)`."""
    R = _check_tail(R, (3, 3), "matrix_to_axis_angle R")
    return _map((R,), ((3, 3),), (3,), lambda m: Rotation.from_matrix(m).as_rotvec())


def geodesic_angle(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Geodesic distance on SO(3), radians in [0, pi]: the angle of `R1^T R2`; `(*, 3, 3) -> (*,)`."""
    R1 = _check_tail(R1, (3, 3), "geodesic_angle R1")
    R2 = _check_tail(R2, (3, 3), "geodesic_angle R2")
    relative = np.swapaxes(R1, -1, -2) @ R2
    return _map((relative,), ((3, 3),), (1,), lambda m: Rotation.from_matrix(m).magnitude()[:, None])[..., 0]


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
