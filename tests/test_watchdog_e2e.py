"""Killing the controller: simbot's watchdog holds the arm within its 20 ms (20 robot
ticks, plus the tick it is noticed on) of the last command, and reports it."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from handover.procs import wait_until
from handover.reach import ReachMonitor, make_script
from shared import messages as m
from tests.cell import cell

pytestmark = pytest.mark.e2e

WATCHDOG_TICKS = 20  # SimbotParams.watchdog_s at 1 kHz, as the Franka's 20 missed packets


def test_killing_the_controller_holds_the_arm_within_20_robot_ticks_of_the_last_command(
        tmp_path):
    commands: list[tuple[float, int, np.ndarray]] = []
    states: list[bytes] = []
    events: list[m.Event] = []
    lock = threading.Lock()

    def on_command(sample):
        with lock:
            cmd = m.TorqueCommand.decode(sample.payload.to_bytes())
            commands.append((time.time(), cmd.seq, cmd.tau))

    def on_state(sample):
        raw = sample.payload.to_bytes()  # decoded after the run: keep this process light
        with lock:
            states.append(raw)

    def on_event(sample):
        with lock:
            events.append(m.Event.decode(sample.payload.to_bytes()))

    with cell("realtime", tmp_path) as (session, topics, group):
        script = make_script(0.4, 20.0, 0.0, 0.3, 100.0, 0.1)
        mon = ReachMonitor(session, topics, script, answer_states=False, record=False)
        subs = [session.declare_subscriber(topics.torque_command, on_command),
                session.declare_subscriber(topics.joint_state, on_state),
                session.declare_subscriber(topics.events("simbot"), on_event)]
        assert wait_until(lambda: len(commands) > 500, 30.0), "the loop never started"
        controller = group.services[1]
        controller.kill()  # SIGKILL: no goodbye message, as in a crash
        killed = time.time()
        time.sleep(0.5)
        for sub in subs:
            sub.undeclare()
        mon.close()
    with lock:
        # The last command the controller sent: by its seq (this process may hear
        # commands late, and out of order with the robot's states).
        last_command, last_seq, last_tau = max(commands, key=lambda c: c[1])
        decoded = [m.JointState.decode(raw) for raw in states]
    decoded.sort(key=lambda s: s.seq)
    assert last_command < killed + 0.005
    # In the robot's own clock and ticks (this process may hear a command late): the state
    # the last command answered, and the first hold after it.
    answered = next(s for s in decoded if s.seq == last_seq)
    first_hold = next(s for s in decoded if s.seq > last_seq and s.holding)
    # Counted in the robot's 1 ms ticks, not in wall time: when the host deschedules the
    # simulator for tens of ms (it does, on a shared VM) its clock stops with it, as a real
    # robot's control loop would not. From the tick the last command reached the robot (the
    # first to apply its torque: every tick until the hold applies the same) to the hold.
    # By the states' seqs, not by counting the states received: this subscriber may miss
    # some (the queued transport drops for one that falls behind), and a count of those
    # received would come out short.
    ran = [s for s in decoded if s.seq < first_hold.seq]
    assert np.allclose(ran[-1].tau, last_tau, rtol=0.0, atol=1e-9)
    first_stale = ran[-1]
    for s in reversed(ran):
        if not np.allclose(s.tau, last_tau, rtol=0.0, atol=1e-9):
            break
        first_stale = s
    stale = first_hold.seq - first_stale.seq
    assert stale <= WATCHDOG_TICKS + 1, f"{stale} ticks on a stale command"
    # Before the hold the arm ran on the last command; from the hold on it is still.
    held = [s for s in decoded if s.seq >= first_hold.seq]
    assert len(held) > 300 and all(s.holding for s in held)
    q = np.array([s.q for s in held])
    assert np.array_equal(q.min(axis=0), q.max(axis=0))
    assert all(np.all(s.dq == 0.0) for s in held)
    holds = [e for e in events if e.code == "watchdog_hold" and e.stamp > answered.stamp]
    assert len(holds) == 1 and "ms ago" in holds[0].detail
