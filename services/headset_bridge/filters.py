"""The bridge's filters (Section IV): a low-pass palm pose and a Kalman hand velocity.

Both take irregular time steps (a headset delivers 30-90 Hz and drops frames) and are
pure: feed them (t, measurement), read the estimate. A time that does not move forward
starts them afresh at the measurement; so does, for the Kalman filter, a gap longer than
its max_gap_s. They take finite measurements within MAX_POSITION_M of the origin, and
refuse others with a ValueError: so their estimates stay finite. (The bridge refuses
implausible hands before they get here: services.headset_bridge.core.)
"""

from __future__ import annotations

import math

import numpy as np

from shared import kernels as shared_kernels
from shared.jit import kernel
from shared.kernels import quat_into_rotation, rotation_into_quat

MAX_POSITION_M = 1e6  # far beyond any hand; the filters' arithmetic stays far from overflow


def _checked(t: float, position: np.ndarray) -> np.ndarray:
    """position (3,) as float64, once t and it are finite and it is within MAX_POSITION_M
    of the origin; ValueError otherwise."""
    p = np.ascontiguousarray(position, dtype=float)  # one signature for the kernels
    if p.shape != (3,):
        raise ValueError(f"position: shape {p.shape}, expected (3,)")
    if not math.isfinite(t):
        raise ValueError(f"time {t} is not finite")
    x, y, z = p.tolist()
    if not math.hypot(x, y, z) <= MAX_POSITION_M:  # also False for NaN
        raise ValueError(f"position {p.tolist()} is not finite or beyond {MAX_POSITION_M:g} m")
    return p


class PoseLowPass:
    """First-order low-pass of a pose: position and quaternion, cut-off `cutoff_hz`.

    The quaternion is blended on the hemisphere of the current estimate and renormalised,
    which is exact enough for the small steps between frames.
    """

    def __init__(self, cutoff_hz: float = 5.0) -> None:
        if cutoff_hz <= 0:
            raise ValueError("cutoff_hz must be > 0")
        self.cutoff_hz = cutoff_hz
        self.t: float | None = None
        self.position = np.zeros(3)
        self.quat = np.array([0.0, 0.0, 0.0, 1.0])

    def reset(self) -> None:
        self.t = None

    def update(self, t: float, pose: np.ndarray) -> np.ndarray:
        """Filter the 4x4 pose measured at time t (s); returns the filtered 4x4 pose."""
        _checked(t, pose[:3, 3])
        if not np.isfinite(pose[:3, :3]).all():
            raise ValueError("pose: the rotation is not finite")
        restart = self.t is None or t <= self.t
        a = 0.0 if restart else 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * (t - self.t))
        out, self.position, self.quat = _low_pass(np.ascontiguousarray(pose, dtype=float),
                                                  self.position, self.quat, a, restart)
        self.t = t
        return out


@kernel(shared_kernels)
def _low_pass(pose, position, quat, a, restart):
    """(filtered 4x4, position, quaternion) after blending the measured pose by a (or
    starting at it): PoseLowPass's step, compiled."""
    q = np.empty(4)
    rotation_into_quat(pose, q)
    if restart:
        position, quat = pose[:3, 3].copy(), q
    else:
        if np.dot(q, quat) < 0:
            q = -q
        position = position + a * (pose[:3, 3] - position)
        quat = quat + a * (q - quat)
        quat = quat / math.sqrt(np.dot(quat, quat))  # quat_normalize's
    out = np.eye(4)
    quat_into_rotation(quat[0], quat[1], quat[2], quat[3], out)
    out[:3, 3] = position
    return out, position, quat


class HandVelocityKalman:
    """Constant-velocity Kalman filter of the palm position: state (p, v) per axis.

    accel_std (m/s^2) is the hand's random acceleration (process noise, white
    acceleration); position_std (m) the tracking noise of the palm position. The default
    keeps a still hand under the gripper module's 5 cm/s with 5 mm of tracking noise at
    72-90 Hz (99th percentile 3.8 cm/s), at the price of some lag in fast moves.

    The textbook equations in the 6x6 form, with the same products in the same order as
    filterpy's KalmanFilter but without its per-call set-up, so that the estimates are
    the same to the last bit; compiled (`_predict_correct`), its products by the same BLAS
    as numpy's.
    """

    def __init__(self, accel_std: float = 0.5, position_std: float = 0.005,
                 max_gap_s: float = 1.0) -> None:
        if max_gap_s <= 0:
            raise ValueError("max_gap_s must be > 0")
        self.accel_std, self.position_std = accel_std, position_std
        # A longer gap starts afresh: a constant velocity means nothing over it (and the
        # noise's dt**4 would overflow for gaps of 1e77 s).
        self.max_gap_s = max_gap_s
        self.x = np.zeros(6)
        self.P = np.eye(6)
        self._H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self._R = np.eye(3) * position_std**2
        self.t: float | None = None

    def reset(self) -> None:
        self.t = None

    def update(self, t: float, position: np.ndarray) -> np.ndarray:
        """Fuse the palm position measured at t (s); returns the velocity (3,), m/s."""
        z = _checked(t, position)
        if self.t is None or not 0.0 < t - self.t <= self.max_gap_s:
            self.x = np.concatenate([z, np.zeros(3)])
            self.P = np.diag([self.position_std**2] * 3 + [0.5**2] * 3)
            self.t = t
            return self.x[3:].copy()
        dt = t - self.t
        self.t = t
        # Discrete white-acceleration noise, per axis (its powers in Python: the compiled
        # dt**4 would multiply, which rounds otherwise).
        a = self.accel_std**2
        self.x, self.P = _predict_correct(self.x, self.P, self._H, self._R, z, dt,
                                          a * (dt**4 / 4), a * (dt**3 / 2), a * dt**2)
        return self.x[3:].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.x[3:].copy()


@kernel(shared_kernels)
def _predict_correct(x, P, H, R, z, dt, pp, pv, vv):
    """(x, P) after the prediction over dt (s) with the noise terms pp, pv, vv, and the
    correction by the measured position z: the 6x6 equations, Joseph form."""
    F, Q, eye = np.eye(6), np.zeros((6, 6)), np.eye(6)
    for i in range(3):
        F[i, i + 3] = dt
        Q[i, i], Q[i, i + 3], Q[i + 3, i], Q[i + 3, i + 3] = pp, pv, pv, vv
    x = np.dot(F, x)
    P = np.dot(np.dot(F, P), F.T) + Q
    y = z - np.dot(H, x)
    PHT = np.dot(P, H.T)
    K = np.dot(PHT, np.linalg.inv(np.dot(H, PHT) + R))
    x = x + np.dot(K, y)
    I_KH = eye - np.dot(K, H)
    # Joseph form: (I - KH) P (I - KH)^T + K R K^T.
    P = np.dot(np.dot(I_KH, P), I_KH.T) + np.dot(np.dot(K, R), K.T)
    return x, P
