"""The Franka's reflexes in simulation: a motion past a limit stops the arm, and the
handover fails as `reflex` with the joint and the limit named."""

from __future__ import annotations

import numpy as np
import pytest

from services.simbot.person import SimulatedPerson
from services.simbot.reflex import ReflexMonitor
from shared.params import SimbotParams
from shared.robot import FR3_LIMITS, PANDA_LIMITS

STILL = np.zeros(3)
Q = (0.0, -0.78, 0.0, -2.36, 0.0, 1.57, 0.78)  # the Franka's ready pose, inside every limit


def _check(monitor, q=None, dq=None, tau=None, linear=STILL, angular=STILL):
    q = np.array(Q) if q is None else q
    return monitor.check(1.0, q, np.zeros(7) if dq is None else dq, tau, linear, angular)


@pytest.mark.parametrize("limits", [PANDA_LIMITS, FR3_LIMITS], ids=["panda", "fr3"])
def test_each_limit_is_a_reflex_naming_what_passed_it(limits):
    monitor = ReflexMonitor(limits)
    assert _check(monitor) is None
    q = np.array(Q)
    q[3] = limits.q_max[3] + 0.01
    r = _check(monitor, q=q)
    assert (r.kind, r.joint, r.limit) == ("joint_position", 4, limits.q_max[3])

    dq = np.zeros(7)
    dq[6] = -1.01 * limits.dq_max[6]
    r = _check(monitor, dq=dq)
    assert (r.kind, r.joint, r.limit) == ("joint_velocity", 7, limits.dq_max[6])
    assert "joint 7" in r.reason and f"{limits.dq_max[6]:.3f} rad/s" in r.reason

    r = _check(monitor, linear=np.array([limits.v_tcp_max + 0.01, 0.0, 0.0]))
    assert (r.kind, r.joint, r.limit) == ("cartesian_velocity", None, limits.v_tcp_max)
    assert "end effector" in r.reason
    r = _check(monitor, angular=np.array([0.0, 0.0, limits.w_tcp_max + 0.01]))
    assert r.kind == "cartesian_rotation"


def test_a_torque_jump_past_the_rate_limit_is_a_reflex_and_the_limit_itself_is_not():
    monitor = ReflexMonitor(PANDA_LIMITS)
    tau = np.zeros(7)
    assert _check(monitor, tau=tau) is None
    step = PANDA_LIMITS.dtau_max * PANDA_LIMITS.tick_s  # 1 Nm a tick: allowed
    assert _check(monitor, tau=tau + step) is None
    jump = tau + 2 * step  # another allowed step on every joint, and half again on joint 2
    jump[1] += 0.5
    r = _check(monitor, tau=jump)
    assert (r.kind, r.joint) == ("torque_rate", 2) and r.value == pytest.approx(1500.0)
    assert r.limit == PANDA_LIMITS.dtau_max
    # A braked tick (no command) and then a command: no history, no jump.
    assert _check(monitor, tau=None) is None
    assert _check(monitor, tau=np.full(7, 30.0)) is None


def test_the_worst_joint_of_the_first_kind_is_the_one_named():
    """Several joints past their limits: the kind first in KINDS (position before speed
    before torque rate before the end effector), and of it the joint furthest past."""
    limits = PANDA_LIMITS
    monitor = ReflexMonitor(limits)
    q, dq = np.array(Q), np.zeros(7)
    q[1] = limits.q_min[1] - 0.01
    q[5] = limits.q_max[5] + 0.03  # the furthest past
    dq[2] = 2.0 * limits.dq_max[2]
    fast = np.array([limits.v_tcp_max + 1.0, 0.0, 0.0])
    r = _check(monitor, q=q, dq=dq, linear=fast)
    assert (r.kind, r.joint, r.limit) == ("joint_position", 6, limits.q_max[5])
    assert r.value == pytest.approx(limits.q_max[5] + 0.03)
    dq[4] = -3.0 * limits.dq_max[4]
    r = _check(monitor, dq=dq, linear=fast)
    assert (r.kind, r.joint, r.value) == ("joint_velocity", 5, -3.0 * limits.dq_max[4])
    r = _check(monitor, linear=fast, angular=np.array([0.0, 9.0, 0.0]))
    assert r.kind == "cartesian_velocity" and r.value == pytest.approx(limits.v_tcp_max + 1.0)


def test_a_joint_driven_past_its_speed_limit_ends_the_handover_as_a_reflex():
    person = SimulatedPerson.build(SimbotParams(), "cardboard_box", "still", 0)
    sim = person.robot
    tau = np.zeros(7)
    tau[6] = 12.0  # the wrist's whole torque, held: joint 7 spins up past 2.61 rad/s
    outcome = None
    for _ in range(3000):
        sim.step(tau)
        outcome = person.after_step(sim.time)
        if outcome.done:
            break
    assert outcome.done and outcome.failure == "reflex", outcome
    assert "joint_velocity: joint 7" in outcome.reason and "2.610 rad/s" in outcome.reason
    assert sim.reflex.joint == 7
    # The arm is stopped where the reflex caught it, whatever is commanded next.
    q = sim.q
    for _ in range(50):
        sim.step(tau)
    assert np.allclose(sim.q, q) and not sim.dq.any()
    # Reset (a recovery) clears it.
    sim.reset(np.array(SimbotParams().start_q), 0.08)
    assert sim.reflex is None


def test_commands_over_a_network_are_rate_limited_as_libfranka_does_not_a_reflex():
    person = SimulatedPerson.build(SimbotParams(), "cardboard_box", "still", 0)
    sim = person.robot
    sim.rate_limit_commands = True
    tau = np.zeros(7)
    sim.step(tau)
    jump = tau.copy()
    jump[0] = 2.0  # a lost command between: two ticks' worth
    sim.step(jump)
    assert sim.reflex is None and sim.rate_limited == 1
    assert sim.applied[0] == pytest.approx(1.0)  # held to 1 Nm a tick
