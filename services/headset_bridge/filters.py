"""The bridge's filters (Section IV): a low-pass palm pose and a Kalman hand velocity.

Both take irregular time steps (a headset delivers 30-90 Hz and drops frames) and are
pure: feed them (t, measurement), read the estimate.
"""

from __future__ import annotations

import math

import numpy as np

from shared.geometry import matrix_to_quat, quat_normalize, quat_to_matrix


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
        q = matrix_to_quat(pose[:3, :3])
        if self.t is None or t <= self.t:
            self.position, self.quat = pose[:3, 3].copy(), q
        else:
            a = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * (t - self.t))
            if q @ self.quat < 0:
                q = -q
            self.position = self.position + a * (pose[:3, 3] - self.position)
            self.quat = quat_normalize(self.quat + a * (q - self.quat))
        self.t = t
        out = np.eye(4)
        out[:3, :3] = quat_to_matrix(self.quat)
        out[:3, 3] = self.position
        return out


class HandVelocityKalman:
    """Constant-velocity Kalman filter of the palm position: state (p, v) per axis.

    accel_std (m/s^2) is the hand's random acceleration (process noise, white
    acceleration); position_std (m) the tracking noise of the palm position. The default
    keeps a still hand under the gripper module's 5 cm/s with 5 mm of tracking noise at
    72-90 Hz (99th percentile 3.8 cm/s), at the price of some lag in fast moves.

    The textbook equations in the 6x6 form, with the same products in the same order as
    filterpy's KalmanFilter (which this replaced: its per-call set-up cost about 70 us a
    frame), so that the estimates are the same to the last bit.
    """

    def __init__(self, accel_std: float = 0.5, position_std: float = 0.005) -> None:
        self.accel_std, self.position_std = accel_std, position_std
        self.x = np.zeros(6)
        self.P = np.eye(6)
        self._F = np.eye(6)  # its dt block is set per step
        self._Q = np.zeros((6, 6))
        self._H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self._R = np.eye(3) * position_std**2
        self._I = np.eye(6)
        self.t: float | None = None

    def reset(self) -> None:
        self.t = None

    def update(self, t: float, position: np.ndarray) -> np.ndarray:
        """Fuse the palm position measured at t (s); returns the velocity (3,), m/s."""
        if self.t is None or t <= self.t:
            self.x = np.concatenate([position, np.zeros(3)])
            self.P = np.diag([self.position_std**2] * 3 + [0.5**2] * 3)
            self.t = t
            return self.x[3:].copy()
        dt = t - self.t
        self.t = t
        self._predict(dt)
        self._correct(np.asarray(position, dtype=float))
        return self.x[3:].copy()

    def _predict(self, dt: float) -> None:
        F, Q = self._F, self._Q
        F[0, 3] = F[1, 4] = F[2, 5] = dt
        # Discrete white-acceleration noise, per axis.
        a = self.accel_std**2
        pp, pv, vv = a * (dt**4 / 4), a * (dt**3 / 2), a * dt**2
        for i in range(3):
            Q[i, i], Q[i, i + 3], Q[i + 3, i], Q[i + 3, i + 3] = pp, pv, pv, vv
        self.x = np.dot(F, self.x)
        self.P = np.dot(np.dot(F, self.P), F.T) + Q

    def _correct(self, z: np.ndarray) -> None:
        H, R, P = self._H, self._R, self.P
        y = z - np.dot(H, self.x)
        PHT = np.dot(P, H.T)
        K = np.dot(PHT, np.linalg.inv(np.dot(H, PHT) + R))
        self.x = self.x + np.dot(K, y)
        I_KH = self._I - np.dot(K, H)
        # Joseph form: (I - KH) P (I - KH)^T + K R K^T.
        self.P = np.dot(np.dot(I_KH, P), I_KH.T) + np.dot(np.dot(K, R), K.T)

    @property
    def velocity(self) -> np.ndarray:
        return self.x[3:].copy()
