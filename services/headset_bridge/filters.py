"""The bridge's filters (Section IV): a low-pass palm pose and a Kalman hand velocity.

Both take irregular time steps (a headset delivers 30-90 Hz and drops frames) and are
pure: feed them (t, measurement), read the estimate.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter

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
    """

    def __init__(self, accel_std: float = 0.5, position_std: float = 0.005) -> None:
        self.accel_std, self.position_std = accel_std, position_std
        self.kf = KalmanFilter(dim_x=6, dim_z=3)
        self.kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
        self.kf.R = np.eye(3) * position_std**2
        self.t: float | None = None

    def reset(self) -> None:
        self.t = None

    def update(self, t: float, position: np.ndarray) -> np.ndarray:
        """Fuse the palm position measured at t (s); returns the velocity (3,), m/s."""
        kf = self.kf
        if self.t is None or t <= self.t:
            kf.x = np.concatenate([position, np.zeros(3)])
            kf.P = np.diag([self.position_std**2] * 3 + [0.5**2] * 3)
            self.t = t
            return kf.x[3:].copy()
        dt = t - self.t
        self.t = t
        kf.F = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
        # Discrete white-acceleration noise, per axis.
        q = self.accel_std**2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        kf.Q = np.kron(q, np.eye(3))
        kf.predict()
        kf.update(np.asarray(position, dtype=float))
        return kf.x[3:].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.kf.x[3:].copy()
