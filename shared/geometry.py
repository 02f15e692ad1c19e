"""Rigid-body geometry: SE(3) poses, rotations and quaternions.

Conventions used across the project:
- Quaternions are (x, y, z, w), unit norm, everywhere (wire, config, code).
- A pose is a 7-vector (px, py, pz, qx, qy, qz, qw) on the wire and a 4x4 homogeneous
  matrix in code. Units are metres.
- The robot base frame is right-handed, Z up, X forward.
"""

from __future__ import annotations

import math

import numpy as np


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w); raises ValueError on a zero or non-finite input."""
    q = np.asarray(q, dtype=float)
    flat = q.ravel()
    n = math.sqrt(float(flat.dot(flat)))  # np.linalg.norm's formula, without its overhead
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion {q.tolist()} has no direction (norm {n})")
    return q / n


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of the unit quaternion q = (x, y, z, w)."""
    # On floats: the controller turns every hand frame's poses into matrices in its loop.
    x, y, z, w = np.asarray(q, dtype=float).ravel().tolist()
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion {[x, y, z, w]} has no direction (norm {n})")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, with w >= 0."""
    r = np.asarray(r, dtype=float)
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4, (r[1, 0] - r[0, 1]) / s]
    q = quat_normalize(np.array(q))
    return q if q[3] >= 0 else -q


def matrices_to_quats(r: np.ndarray) -> np.ndarray:
    """matrix_to_quat of a stack of rotation matrices (..., 3, 3) at once: (..., 4), each
    with w >= 0, the same numbers as one at a time (the same branch and operations)."""
    r = np.asarray(r, dtype=float)
    m = r.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    first = tr > 0
    second = ~first & (m[:, 0, 0] > m[:, 1, 1]) & (m[:, 0, 0] > m[:, 2, 2])
    third = ~first & ~second & (m[:, 1, 1] > m[:, 2, 2])
    q = np.empty((len(m), 4))
    for branch, mask in enumerate((first, second, third, ~(first | second | third))):
        rows = np.flatnonzero(mask)
        if rows.size:  # only the rows of this branch: no square root of a negative
            q[rows] = _quat_branch(branch, m[rows], tr[rows])
    n = np.sqrt(q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1] + q[:, 2] * q[:, 2] + q[:, 3] * q[:, 3])
    if not (np.isfinite(n).all() and (n >= 1e-9).all()):
        raise ValueError("a matrix with no rotation's quaternion")
    q = q / n[:, None]
    return np.where(q[:, 3:] >= 0, q, -q).reshape(*r.shape[:-2], 4)


def _quat_branch(branch: int, r: np.ndarray, tr: np.ndarray) -> np.ndarray:
    """matrix_to_quat's branch `branch` for rows r (n, 3, 3) with traces tr (n,)."""
    r00, r01, r02 = r[:, 0, 0], r[:, 0, 1], r[:, 0, 2]
    r10, r11, r12 = r[:, 1, 0], r[:, 1, 1], r[:, 1, 2]
    r20, r21, r22 = r[:, 2, 0], r[:, 2, 1], r[:, 2, 2]
    if branch == 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s, s / 4]
    elif branch == 1:
        s = 2.0 * np.sqrt(1.0 + r00 - r11 - r22)
        q = [s / 4, (r01 + r10) / s, (r02 + r20) / s, (r21 - r12) / s]
    elif branch == 2:
        s = 2.0 * np.sqrt(1.0 + r11 - r00 - r22)
        q = [(r01 + r10) / s, s / 4, (r12 + r21) / s, (r02 - r20) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + r22 - r00 - r11)
        q = [(r02 + r20) / s, (r12 + r21) / s, s / 4, (r10 - r01) / s]
    return np.stack(q, axis=1)


def axis_angle_to_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation of `angle` radians about `axis` (Rodrigues)."""
    return rodrigues(*rodrigues_terms(axis), angle)


def rodrigues_terms(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """([u]x, [u]x^2) for the unit vector u along `axis`: what every rotation about that
    axis shares, so that rotations about a fixed axis need only `rodrigues`."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    k = skew(axis)
    return k, k @ k


def rodrigues(k: np.ndarray, kk: np.ndarray, angle: float) -> np.ndarray:
    """Rotation of `angle` radians about the axis whose rodrigues_terms are (k, kk)."""
    return _EYE3 + np.sin(angle) * k + (1 - np.cos(angle)) * kk


_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


def rotation_angle(r: np.ndarray) -> float:
    """Angle (rad, in [0, pi]) of the axis-angle form of the rotation matrix r."""
    c = (np.trace(r) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def rotation_vector(r: np.ndarray) -> np.ndarray:
    """Axis times angle (rad, angle in [0, pi]) of the rotation matrix r (its log map)."""
    angle = rotation_angle(r)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if angle < 1e-6:
        return 0.5 * w
    if np.pi - angle > 1e-3:
        return angle / (2.0 * math.sin(angle)) * w
    # Near pi the skew part vanishes: the axis is the column of (R + I) / 2 with the
    # largest diagonal, its sign taken from the skew part.
    b = 0.5 * (r + np.eye(3))
    i = int(np.argmax(np.diag(b)))
    axis = b[:, i] / math.sqrt(max(b[i, i], 1e-12))
    if axis @ w < 0:
        axis = -axis
    return angle * axis / np.linalg.norm(axis)


LEVI_CIVITA = np.zeros((3, 3, 3))
LEVI_CIVITA[0, 1, 2] = LEVI_CIVITA[1, 2, 0] = LEVI_CIVITA[2, 0, 1] = 1.0
LEVI_CIVITA[0, 2, 1] = LEVI_CIVITA[2, 1, 0] = LEVI_CIVITA[1, 0, 2] = -1.0


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for (3,) or (n, 3) arrays; several times faster than np.cross on small inputs."""
    return np.einsum("ijk,...j,...k->...i", LEVI_CIVITA, a, b)


def unit(v: np.ndarray) -> np.ndarray:
    """v / |v| for a 3-vector (cheaper than np.linalg.norm on the 1 kHz path)."""
    return v / math.sqrt(float(v @ v))


def skew(v: np.ndarray) -> np.ndarray:
    """Matrix [v]x such that [v]x @ u = v x u."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def make_pose(position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform from a position (3,) and a rotation matrix (3, 3)."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = position
    return t


def pose_to_matrix(pose7: np.ndarray) -> np.ndarray:
    """4x4 transform of a wire pose (px, py, pz, qx, qy, qz, qw)."""
    pose7 = np.asarray(pose7, dtype=float)
    (r0, r1, r2), p = quat_to_matrix(pose7[3:]).tolist(), pose7[:3].tolist()
    return np.array([r0 + [p[0]], r1 + [p[1]], r2 + [p[2]], [0.0, 0.0, 0.0, 1.0]])


def matrix_to_pose(t: np.ndarray) -> np.ndarray:
    """Wire pose (px, py, pz, qx, qy, qz, qw) of a 4x4 transform."""
    return np.concatenate([t[:3, 3], matrix_to_quat(t[:3, :3])])


def frame_from_points(
    left: np.ndarray, right: np.ndarray, base: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal frame spanned by three VMC points (rows left, right, base).

    The origin is the midpoint of `left` and `right`, y points from right to left, and z
    points from `base` toward the origin (orthogonalised against y): the TCP frame that
    the points were placed on. Returns (origin, rotation).
    """
    origin = 0.5 * (left + right)
    y = unit(left - right)
    z = origin - base
    z = unit(z - (z @ y) * y)
    return origin, np.column_stack([cross(y, z), y, z])


def points_frame_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad, in [0, pi]) of the rotation between the frames (frame_from_points) that
    two triples of VMC points span, rows left, right, base: Table I's angle measure."""
    return rotation_angle(frame_from_points(*a)[1].T @ frame_from_points(*b)[1])
