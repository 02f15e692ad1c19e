"""Compiled twins of a few shared conversions, for the kernels that need them.

Each gives the same numbers as its Python original to the last bit (tests/test_geometry.py,
tests/test_headset_protocol.py). They live apart so that importing shared.geometry or
shared.headset does not load numba: a process that never converts a hand frame (the
recorder beside a 1 kHz loop) keeps numba, its memory and its import out.
"""

from __future__ import annotations

import math

import numpy as np

from shared.jit import kernel


# error_model numpy: a zero quaternion (an untracked joint may be anything) gives NaN, as
# numpy's division does, instead of raising.
@kernel(error_model="numpy")
def relative_poses(origin, rotation, conjugate, poses, to_robot, sign, quat_to_robot,
                    quat_sign):
    """shared.headset.relative_poses_to_anchor, compiled, joint by joint: R_a^T (p - p_a)
    for each position (the product by BLAS, as numpy's), and conj(q_a) * unit(q) with
    w >= 0 for each quaternion, in the axis maps it passes; the same operations in the
    same order as the array expressions they replaced, so the same numbers to the last
    bit."""
    n = poses.shape[0]
    shifted = np.empty((n, 3))
    out = np.empty((n, 7))
    cx, cy, cz, cw = conjugate[0], conjugate[1], conjugate[2], conjugate[3]
    for i in range(n):
        for k in range(3):
            shifted[i, k] = poses[i, to_robot[k]] * sign[k] - origin[k]
        x, y, z, w = (poses[i, 3 + quat_to_robot[0]] * quat_sign[0],
                      poses[i, 3 + quat_to_robot[1]] * quat_sign[1],
                      poses[i, 3 + quat_to_robot[2]] * quat_sign[2],
                      poses[i, 3 + quat_to_robot[3]] * quat_sign[3])
        norm = math.sqrt(x * x + y * y + z * z + w * w)
        x, y, z, w = x / norm, y / norm, z / norm, w / norm
        qx = cw * x + cx * w + cy * z - cz * y  # the Hamilton product conj(q_a) * q
        qy = cw * y - cx * z + cy * w + cz * x
        qz = cw * z + cx * y - cy * x + cz * w
        qw = cw * w - cx * x - cy * y - cz * z
        flip = -1.0 if qw < 0 else 1.0
        out[i, 3], out[i, 4], out[i, 5], out[i, 6] = qx * flip, qy * flip, qz * flip, qw * flip
    out[:, :3] = np.dot(shifted, rotation)
    return out


@kernel()
def quat_into_rotation(x, y, z, w, r):
    """shared.geometry.quat_to_matrix's rotation of (x, y, z, w), written into r[:3, :3]
    (the bridge's low-pass). The Python one stays: a service that never loads numba never
    stalls on its first call."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    r[0, 0], r[0, 1], r[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
    r[1, 0], r[1, 1], r[1, 2] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
    r[2, 0], r[2, 1], r[2, 2] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)


@kernel()
def rotation_into_quat(r, q):
    """shared.geometry.matrix_to_quat of r[:3, :3], written into q (4,); NaN for a matrix
    that is not finite. (It writes, not returns: numba 0.68 fails to hand an array back to Python
    from a cached function that compiled code called first.)"""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q[0], q[1], q[2], q[3] = ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s,
                                  (r[1, 0] - r[0, 1]) / s, s / 4)
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q[0], q[1], q[2], q[3] = (s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s,
                                  (r[2, 1] - r[1, 2]) / s)
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q[0], q[1], q[2], q[3] = ((r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s,
                                  (r[0, 2] - r[2, 0]) / s)
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q[0], q[1], q[2], q[3] = ((r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4,
                                  (r[1, 0] - r[0, 1]) / s)
    q[:] = q / math.sqrt(np.dot(q, q))  # quat_normalize's: the same BLAS dot as numpy's
    if not q[3] >= 0:
        q[:] = -q
