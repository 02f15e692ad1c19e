"""The bridge's filters: Kalman hand velocity on known trajectories, low-pass palm pose.

Bounds, for 5 mm of palm tracking noise at 72-90 Hz (irregular frames): a still hand reads
below the gripper module's 5 cm/s in 99% of frames; a steady 0.3 m/s motion is estimated
within 3 cm/s once settled; a 30 cm minimum-jerk move in 1 s (peak 0.56 m/s) within
10 cm/s RMS.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.headset_bridge.filters import HandVelocityKalman, PoseLowPass
from services.simbot.human import min_jerk
from shared.geometry import axis_angle_to_matrix, make_pose, rotation_angle

NOISE = 0.005
HOME = np.array([0.6, 0.0, 0.35])


@pytest.fixture
def frame_times(rng):
    return np.cumsum(rng.uniform(1 / 90, 1 / 72, 500))


def test_a_still_hand_reads_below_the_activation_speed(rng, frame_times):
    kf = HandVelocityKalman()
    speeds = [np.linalg.norm(kf.update(t, HOME + rng.normal(0, NOISE, 3)))
              for t in frame_times]
    assert np.percentile(speeds[60:], 99) < 0.05


def test_a_steady_motion_is_estimated_within_3cm_per_s(rng, frame_times):
    kf = HandVelocityKalman()
    v = np.array([0.0, 0.3, 0.0])
    est = [kf.update(t, HOME + v * t + rng.normal(0, NOISE, 3)) for t in frame_times]
    errors = np.linalg.norm(np.array(est) - v, axis=1)[frame_times > 1.5]
    assert errors.mean() < 0.03


def test_a_minimum_jerk_move_is_tracked_within_10cm_per_s_rms(rng, frame_times):
    kf = HandVelocityKalman()
    errors = []
    for t in frame_times:
        s, ds = min_jerk(t - 1.0)
        truth = np.array([0.0, 0.3 * ds if 0 < t - 1.0 < 1.0 else 0.0, 0.0])
        est = kf.update(t, HOME + np.array([0.0, 0.3 * s, 0.0]) + rng.normal(0, NOISE, 3))
        errors.append(np.linalg.norm(est - truth))
    assert math.sqrt(np.mean(np.square(errors[60:]))) < 0.10


def test_low_pass_follows_a_step_with_its_time_constant():
    lp = PoseLowPass(cutoff_hz=5.0)
    lp.update(0.0, make_pose(HOME, np.eye(3)))
    tau = 1.0 / (2 * math.pi * 5.0)
    out = lp.update(tau, make_pose(HOME + [0.1, 0, 0], axis_angle_to_matrix([0, 0, 1], 0.2)))
    assert out[0, 3] - HOME[0] == pytest.approx(0.1 * (1 - math.exp(-1)), rel=1e-6)
    assert rotation_angle(out[:3, :3]) == pytest.approx(0.2 * (1 - math.exp(-1)), rel=0.02)


def test_low_pass_cuts_tracking_noise(rng, frame_times):
    lp = PoseLowPass(cutoff_hz=5.0)
    out = [lp.update(t, make_pose(HOME + rng.normal(0, NOISE, 3), np.eye(3)))[:3, 3]
           for t in frame_times]
    assert np.std(np.array(out[20:]) - HOME) < 0.6 * NOISE


def test_the_kalman_filter_gives_filterpys_estimates_to_the_last_bit(rng, frame_times):
    kalman = pytest.importorskip("filterpy.kalman")
    kf, ref = HandVelocityKalman(), kalman.KalmanFilter(dim_x=6, dim_z=3)
    ref.H, ref.R = np.hstack([np.eye(3), np.zeros((3, 3))]), np.eye(3) * 0.005**2
    for i, t in enumerate(frame_times):
        z = HOME + rng.normal(0, NOISE, 3)
        if i == 0:
            ref.x, ref.P = np.concatenate([z, np.zeros(3)]), np.diag([0.005**2] * 3 + [0.25] * 3)
            kf.update(t, z)
            continue
        dt = t - frame_times[i - 1]
        ref.F = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
        ref.Q = np.kron(0.5**2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]),
                        np.eye(3))
        ref.predict()
        ref.update(z)
        assert np.array_equal(kf.update(t, z), ref.x[3:])
    assert np.array_equal(kf.P, ref.P)
