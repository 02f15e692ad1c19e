"""The Franka driver's decisions (services.franka.core), without a robot."""

import numpy as np
import pytest

from services.franka.core import (
    DriverParams,
    TorqueAge,
    TorqueRamp,
    classify_error,
    hold_torque,
    start_refusal,
)
from shared.robot import FR3_LIMITS, PANDA_LIMITS
from shared.torque import TorqueLimiter


def test_the_drivers_limiter_clips_to_the_fr3s_limits_and_one_newton_metre_per_tick():
    limiter = TorqueLimiter(FR3_LIMITS)  # what the driver sends every torque through
    sent = [limiter.limit(np.array([80.0, -80.0, 0.0, 0.0, 30.0, 0.0, 0.0]))
            for _ in range(100)]
    steps = np.abs(np.diff(np.vstack([np.zeros(7)] + [tau for tau, _ in sent]), axis=0))
    assert steps.max() <= 1.0 + 1e-12  # dtau_max 1000 Nm/s at 1 kHz
    assert sent[-1][0][0] == 80.0 and sent[-1][0][1] == -80.0
    assert sent[-1][0][4] == 12.0 and sent[-1][1]  # the wrist's 12 Nm, not the 30 asked


def test_a_non_finite_request_holds_the_last_torque_sent():
    limiter = TorqueLimiter(PANDA_LIMITS)
    limiter.limit(np.full(7, 0.5))
    held, changed = limiter.limit(np.array([np.nan, 0, 0, 0, 0, 0, 0]))
    assert changed and limiter.refused and np.array_equal(held, np.full(7, 0.5))
    limiter.limit(np.full(7, 0.4))
    assert not limiter.refused


def test_the_ramp_starts_at_zero_and_reaches_the_command_smoothly():
    ramp = TorqueRamp(0.5)
    assert ramp.scale(10.0) == 0.0  # not started: nothing goes out
    ramp.start(10.0)
    scales = [ramp.scale(10.0 + k * 0.001) for k in range(601)]
    assert scales[0] == 0.0 and scales[1] < 1e-4  # the first tick does not jump
    assert np.all(np.diff(scales) >= 0) and scales[500] == 1.0 and ramp.done(10.5)
    assert max(np.diff(scales)) < 0.004  # at most 1.5 / 500 of the command per tick


def test_the_safe_start_names_what_is_too_large_and_by_how_much():
    p = DriverParams(max_start_energy=2.0, max_start_torque=10.0)
    assert start_refusal(0.5, np.ones(7), p) is None
    assert start_refusal(5.0, np.zeros(7), p) == (
        "virtual energy at start 5.00 J exceeds the bound 2.00 J by 3.00 J")
    why = start_refusal(0.1, np.array([0, 0, -25.0, 0, 0, 0, 0]), p)
    assert why == ("first commanded torque 25.00 Nm at joint 3 exceeds the bound "
                   "10.00 Nm by 15.00 Nm")
    assert "unknown" in start_refusal(None, np.zeros(7), p)
    assert "finite" in start_refusal(0.1, np.array([np.inf] + [0.0] * 6), p)


def test_stale_commands_are_held_with_damping_only():
    tau = hold_torque(np.array([1.0, 0, 0, 0, 0, 0, -2.0]), DriverParams())
    assert tau[0] < 0 and tau[6] > 0 and np.all(tau[1:6] == 0)


@pytest.mark.parametrize("kind, message, names, code", [
    ("TorqueSignalTimeoutException", "SimpleTorqueMotion did not receive a new torque "
     "signal for 0.051000s", (), "torque_watchdog"),
    ("ControlException", 'libfranka: Move command aborted: motion aborted by reflex! '
     '["joint_velocity_violation"]', (), "reflex_joint_limits"),
    ("ControlException", "aborted by reflex", ("cartesian_reflex",), "reflex_collision"),
    ("ControlException", 'reflex! ["cartesian_velocity_violation"]', (),
     "reflex_cartesian_limits"),
    ("ControlException", 'reflex! ["communication_constraints_violation"]', (),
     "communication_lost"),
    ("NetworkException", "libfranka: UDP receive: Timeout", (), "communication_lost"),
    ("ControlException", "something new", (), "robot_error"),
])
def test_robot_errors_keep_the_robots_own_reason(kind, message, names, code):
    error = classify_error(kind, message, names)
    assert error.code == code and error.reason == message
    assert set(names) <= set(error.names)


def test_torque_age_counts_every_robot_tick_a_torque_was_applied():
    age = TorqueAge()
    age.cover(100, 101, 100)  # answered before the next tick: 1 ms old
    age.cover(101, 104, 101)  # the loop slept through 3 ticks: 1, 2 and 3 ms old
    age.cover(104, 105, None)  # nothing in force: nothing counted
    s = age.summary()
    assert s["robot_ticks"] == 4 and s["torque_age_over_2ms"] == 1
    assert s["torque_age_ms_max"] == pytest.approx(3.0, rel=0.01)


def test_driver_parameters_out_of_range_are_refused():
    with pytest.raises(ValueError, match="command_timeout_s"):
        DriverParams(command_timeout_s=0.1)
    with pytest.raises(ValueError, match="hold_damping"):
        DriverParams(hold_damping=(1.0,) * 6)
