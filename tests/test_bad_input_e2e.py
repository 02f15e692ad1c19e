"""Malformed and non-finite messages on every topic the services read are rejected with a
reason and counted; they never crash a service or reach the torques."""

from __future__ import annotations

import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh

from handover.procs import wait_until
from handover.reach import ReachMonitor, make_script
from shared import messages as m
from shared.robot import PANDA
from tests.cell import cell

pytestmark = pytest.mark.e2e


def bad_payloads(good: m.Message) -> list[bytes]:
    """Garbage, truncation, wrong sizes and NaN versions of a valid message."""
    body = msgpack.unpackb(good.encode())
    out = [b"", b"\x00\x01garbage", good.encode()[:-3], msgpack.packb({"_t": "Nope"}),
           b"z" * (m.MAX_MESSAGE_BYTES + 10)]
    for name, value in body.items():
        if isinstance(value, bytes):
            out.append(msgpack.packb({**body, name: np.full(len(value) // 8, np.nan)
                                      .tobytes()}))
            out.append(msgpack.packb({**body, name: value[:-8]}))
        elif isinstance(value, float):
            out.append(msgpack.packb({**body, name: float("nan")}))
    return out


def test_bad_messages_are_counted_and_never_reach_the_torques(tmp_path):
    z7 = np.zeros(7)
    good = {
        "joint_state": m.JointState(stamp=1.0, seq=1, q=z7, dq=z7, tau=z7, tau_ext=z7,
                                    gripper_width=0.08,
                                    robot_adds_gravity=False, holding=False),
        "hand_target": m.HandTarget(stamp=1.0, grasp_pose=[0.5, 0, 0.3, 1, 0, 0, 0],
                                    twist=np.zeros(6), palm_pose=[0.6, 0, 0.3, 0, 0, 0, 1],
                                    tracking=True,  # with the skeleton: each variant is bad
                                    hand_joints=np.full((26, 4), 1.0)),
        "alpha": m.Alpha(stamp=1.0, alpha=0.05),
        "torque_command": m.TorqueCommand(stamp=1.0, seq=1, tau=z7),
        "gripper_command": m.GripperCommand(stamp=1.0, seq=1, action="move", width=0.04,
                                            speed=0.05, force=10.0),
    }
    health: dict[str, dict] = {}
    alphas: list[float] = []
    states: list[m.JointState] = []
    lock = threading.Lock()

    def on_health(sample):
        h = m.ServiceHealth.decode(sample.payload.to_bytes())
        with lock:
            health[h.service] = h.counters

    def on_diag(sample):
        alphas.append(m.ControllerDiagnostics.decode(sample.payload.to_bytes()).alpha)

    def on_state(sample):
        try:  # this test's own garbage arrives here too
            state = m.JointState.decode(sample.payload.to_bytes())
        except m.MessageError:
            return
        with lock:
            states.append(state)

    commands: list[tuple[float, m.TorqueCommand]] = []  # (arrival, the controller's)

    def on_command(sample):
        try:
            command = m.TorqueCommand.decode(sample.payload.to_bytes())
        except m.MessageError:
            return
        with lock:
            commands.append((time.monotonic(), command))

    sent: dict[str, int] = {}
    with cell("realtime", tmp_path) as (session, topics, group):
        mon = ReachMonitor(session, topics, make_script(0.3, 0.0, 0.0, 0.3, 100.0, 0.1),
                           answer_states=False, record=False)
        subs = [session.declare_subscriber(topics.health("*"), on_health),
                session.declare_subscriber(topics.joint_state, on_state),
                session.declare_subscriber(topics.torque_command, on_command)]
        # The controller must be up (it reports health) and driving the arm.
        assert wait_until(lambda: len(states) > 300 and "controller" in health
                          and not states[-1].holding, 30.0)
        pubs = {name: session.declare_publisher(  # BLOCK: every bad message must arrive
            getattr(topics, name), congestion_control=zenoh.CongestionControl.BLOCK)
            for name in good}
        time.sleep(0.3)
        with lock:
            first_state = len(states)  # from here on, the garbage is arriving
        garbage_from = time.monotonic()
        for _ in range(3):
            for name, msg in good.items():
                for payload in bad_payloads(msg):
                    pubs[name].put(payload)
                    sent[name] = sent.get(name, 0) + 1
                    time.sleep(0.001)
        garbage_to = time.monotonic()
        # A good alpha after all that garbage still gets through, and is used.
        session.declare_publisher(topics.alpha).put(m.Alpha(stamp=2.0, alpha=0.04).encode())
        time.sleep(2.5)  # health is published about once a second
        subs.append(session.declare_subscriber(topics.diagnostics, on_diag))
        assert wait_until(lambda: len(alphas) > 10, 5.0)
        group.check_alive()
        for sub in subs:
            sub.undeclare()
        mon.close()

    # Oversized payloads are refused before decoding and counted the same way.
    with lock:
        ctrl, sim = health["controller"], health["simbot"]
        tail = states[-1000:]
        during = states[first_state:]
        answered = [c for t, c in commands if garbage_from <= t <= garbage_to + 0.5]
    for name in ("joint_state", "hand_target", "alpha"):
        assert ctrl.get(f"rejected.{name}", 0) >= sent[name], ctrl
    for name in ("torque_command", "gripper_command"):
        assert sim.get(f"rejected.{name}", 0) >= sent[name], sim
    # The loop kept running on good commands, with finite torques only. (A realtime loop
    # on a loaded 2-core VM may still miss its 20 ms watchdog now and then: that is a
    # latency matter, measured by scripts/bench_realtime.py, not one of bad input: a
    # host freeze of 100 ms holds the arm for 80 of these 1000 ticks.)
    assert sum(not s.holding for s in tail) >= 0.75 * len(tail)
    assert all(np.isfinite(s.tau).all() and np.isfinite(s.q).all() for s in during)
    # While the garbage arrived, the controller went on answering the robot, and every
    # torque it sent was finite and within the arm's limits.
    window_ticks = 1000 * (garbage_to + 0.5 - garbage_from)
    assert len(answered) >= 0.5 * window_ticks, (len(answered), window_ticks)
    tau_max = np.array(PANDA.limits.tau_max)
    assert all(np.isfinite(c.tau).all() and np.all(np.abs(c.tau) <= tau_max + 1e-9)
               for c in answered)
    assert alphas[-1] == pytest.approx(0.04)
