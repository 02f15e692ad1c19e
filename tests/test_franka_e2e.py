"""The Franka driver against franky-sim: the real robot's network protocol, franky-control's
real 1 kHz loop, an FR3 simulated in MuJoCo. Every test starts (and stops) its own
franky-sim on a loopback address of its own, the driver as the cell's router, and what
else it needs, as real processes over Zenoh."""

from __future__ import annotations

import argparse
import os
import signal
import threading
import time
import uuid
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import zenoh

from handover import robot as robot_cli
from handover.procs import ServiceGroup, free_port, wait_until
from handover.reach import (
    FRANKY_SIM_START_Q,
    ReachMonitor,
    make_script,
    run_reach,
    start_franky_sim,
)
from shared import components as table
from shared import messages as m
from shared.bus import BusConfig, open_session
from shared.robot import FR3
from tests.test_bad_input_e2e import bad_payloads

pytestmark = pytest.mark.e2e


@pytest.fixture(autouse=True)
def _franky():
    """franky-control and franky-sim are real parts: missing, each test here skips (and
    fails under --skips-fail), the rest of the suite still runs."""
    pytest.importorskip("franky")
    pytest.importorskip("franky_sim")
TAU_MAX = np.array(FR3.limits.tau_max)


class Watch:
    """What the test sees of the cell: joint states (holding, the torque franky applied),
    events, and the newest health of each service."""

    def __init__(self, session, topics) -> None:
        self.lock = threading.Lock()
        self.states: list[m.JointState] = []
        self.events: list[m.Event] = []
        self.health: dict[str, m.ServiceHealth] = {}
        self.hand: list[m.GripperState] = []
        self.modes: list[str] = []  # RobotInfo.mode, in order
        self.subs = [
            session.declare_subscriber(topics.robot_info, self._keeper(
                m.RobotInfo, lambda info: self.modes.append(info.mode))),
            session.declare_subscriber(topics.gripper_state,
                                       self._keeper(m.GripperState, self.hand.append)),
            session.declare_subscriber(topics.joint_state,
                                       self._keeper(m.JointState, self.states.append)),
            session.declare_subscriber(topics.events("*"),
                                       self._keeper(m.Event, self.events.append)),
            session.declare_subscriber(topics.health("*"), self._keeper(
                m.ServiceHealth, lambda h: self.health.__setitem__(h.service, h))),
        ]

    def _keeper(self, kind, keep):
        """A subscriber callback: decode a `kind` message and `keep` it, under the lock."""
        def handler(sample) -> None:
            msg = kind.decode(sample.payload.to_bytes())
            with self.lock:
                keep(msg)
        return handler

    def wait_running(self, timeout_s: float = 20.0) -> None:
        """Until the driver runs torque control. Its RobotInfo (about 1 Hz) says so even
        when the torque_enabled event came before this watch subscribed."""
        assert wait_until(lambda: "running" in self.modes or
                          self.event("torque_enabled") is not None, timeout_s), \
            f"torque control not enabled within {timeout_s} s; events {self.codes()}"

    def hand_now(self) -> m.GripperState | None:
        with self.lock:
            return self.hand[-1] if self.hand else None

    def codes(self) -> list[str]:
        with self.lock:
            return [e.code for e in self.events]

    def event(self, code: str, after: float = 0.0) -> m.Event | None:
        """The first `code` event stamped after `after`."""
        with self.lock:
            return next((e for e in self.events if e.code == code and e.stamp > after),
                        None)

    def wait_for(self, code: str, timeout_s: float = 10.0, after: float = 0.0) -> m.Event:
        assert wait_until(lambda: self.event(code, after) is not None, timeout_s), \
            f"no {code} event within {timeout_s} s; events: {self.codes()}"
        return self.event(code, after)

    def since(self, t: float) -> list[m.JointState]:
        with self.lock:
            return [s for s in self.states if s.stamp >= t]

    def counter(self, service: str, name: str) -> int:
        with self.lock:
            h = self.health.get(service)
        return 0 if h is None else int(h.counters.get(name, 0))

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


@contextmanager
def franka_cell(log_dir: Path, controller: str, driver_args: tuple[str, ...] = (),
                standalone_controller: bool = True, friction: str = "franky-sim"):
    """franky-sim, the driver (router) and, standalone, the controller service; yields
    (session, topics, services by name, bus)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="client", connect=(endpoint,),
                    prefix=f"handover/test/{uuid.uuid4().hex[:10]}")
    with ServiceGroup() as sim:
        host = start_franky_sim(sim, log_dir)
        with ServiceGroup() as group:
            common = ["--prefix", bus.prefix, "--log-level", "INFO", "--robot", "fr3"]
            services = {"franka": group.start(
                "franka", "handover.driver",
                common + ["--mode", "router", "--listen", endpoint, "--fci-host", host,
                          "--friction", friction, "--controller", controller,
                          *driver_args], log_dir)}
            if controller == "standalone" and standalone_controller:
                services["controller"] = group.start(
                    "controller", "services.controller.service",
                    common + ["--mode", "client", "--connect", endpoint,
                              "--timing", "realtime"], log_dir)
            with open_session(bus) as session:
                yield session, bus.topics, services, bus


def _reach_args(controller: str, logs: Path) -> argparse.Namespace:
    return argparse.Namespace(
        robot="franky-sim", model="fr3", timing="realtime", profile="authoritative",
        controller=controller, set=[], distance=0.40, yaw=20.0, static_s=3.0,
        move_distance=0.30, move_speed=0.30, settle_s=2.0, seed=None, gripper=False,
        timeout_s=90.0, record_q=None, logs=str(logs), json=True, log_level="INFO",
        rt_priority=0)


def test_reach_against_franky_sim_converges_within_limits_without_a_watchdog_trip(tmp_path):
    r = run_reach(_reach_args("hosted", tmp_path), tmp_path)
    assert r["finished"] and r["robot"] == "franky-sim" and r["model"] == "fr3"
    assert r["converged"], r
    assert r["reconvergence_s"] is not None, "lost the target after it moved"
    # What reached the robot: franky's applied torque (tau_J_d) in every joint state.
    assert r["max_torque_ratio"] < 1.0 and r["max_torque_rate_nm_s"] <= 1000.0 + 1e-6
    assert r["joint_limit_violations"] == 0
    assert r["watchdog_trips"] == 0 and r["driver_mode"] == "running"
    assert r["torque_age_ms_p50"] == pytest.approx(1.0, abs=0.05)
    assert 0.2 < r["real_time_factor"] <= 1.05


def _send_for(pub, make, seconds: float, period: float = 0.001) -> None:
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        pub.put(make())
        time.sleep(period)


def test_a_stalled_stream_is_reported_with_the_robots_reason_and_recovered_on_request(
        tmp_path):
    with franka_cell(tmp_path, "hosted") as (session, topics, services, bus):
        watch = Watch(session, topics)
        try:
            watch.wait_running()
            time.sleep(0.5)
            # The driver process stops for 150 ms (a page fault storm, a debugger): its
            # torque stream stops, franky's 50 ms signal watchdog ends torque control.
            pid = services["franka"].pid
            os.kill(pid, signal.SIGSTOP)
            time.sleep(0.15)
            os.kill(pid, signal.SIGCONT)
            fault = watch.wait_for("torque_watchdog", 5.0)
            # franky's watchdog, or the driver's own check of it, whichever saw it first
            assert "did not receive a new torque signal" in fault.detail \
                or "the torque was not updated for" in fault.detail, fault.detail
            assert "handover robot recover" in fault.detail
            t_fault = time.time() + 0.1
            time.sleep(0.5)
            assert all(s.holding for s in watch.since(t_fault)), "torque after a fault"
            assert watch.event("recovered") is None  # never on its own
            code = robot_cli.main(["recover", "--by", "test", "--prefix", bus.prefix,
                                   "--mode", "client", "--connect", *bus.connect])
            assert code == 0
            watch.wait_for("recovered", 5.0)
            watch.wait_for("torque_enabled", 10.0, after=t_fault)
            time.sleep(0.3)
            assert not watch.since(time.time() - 0.1)[-1].holding
        finally:
            watch.close()


def test_a_killed_controller_holds_the_arm_and_nothing_past_the_limits_reaches_franky(
        tmp_path):
    # No friction feedforward: franky adds it after its rate limit (it flips with the
    # joints' speed), so only without it is franky's applied torque the driver's own.
    with franka_cell(tmp_path, "standalone", friction="none") as (session, topics,
                                                                 services, bus):
        watch = Watch(session, topics)
        script = make_script(0.3, 20.0, 0.0, 0.3, 60.0, 0.1, robot=FR3,
                             start_q=FRANKY_SIM_START_Q)
        mon = None
        try:
            # The safe start enables torque with no target pulling; then the target.
            watch.wait_running()
            mon = ReachMonitor(session, topics, script, answer_states=False, record=False)
            assert wait_until(lambda: watch.event("armed") is not None, 5.0)
            time.sleep(1.0)  # moving toward the target
            services["controller"].kill()
            t_kill = time.time()
            hold = watch.wait_for("watchdog_hold", 2.0)
            assert hold.stamp - t_kill < 0.1
            time.sleep(1.0)
            held = watch.since(t_kill + 0.05)
            assert held and all(s.holding for s in held)
            assert np.abs(held[-1].dq).max() < 0.05, "the held arm did not come to rest"
            # A rogue sender's torque jumps, and a NaN, on the command topic: the limiter
            # lets out at most 1 Nm per tick and never past the limits.
            # It answers the newest joint state, as a controller would.
            pub = session.declare_publisher(topics.torque_command)
            jump = np.array([80.0, -80.0, 80.0, -80.0, 12.0, -12.0, 12.0]) * 1.5
            _send_for(pub, lambda: m.TorqueCommand(stamp=time.time(), seq=watch.states[-1].seq,
                                                   tau=jump).encode(), 0.3)
            pub.put(b"\x93\xcb\x7f\xf8" + b"\x00" * 20)  # not a TorqueCommand
            # (the health report comes about once a second)
            assert wait_until(lambda: watch.counter("franka", "rejected.torque_command"), 3.0)
            states = watch.since(t_kill - 2.0)
            applied = np.array([s.tau for s in states])
            assert np.abs(applied / TAU_MAX).max() <= 1.0 + 1e-9
            # At most 1 Nm per robot tick (1000 Nm/s): the samples are the driver's, a
            # busy loop's a few ticks apart, so the bound is per millisecond between
            # them, with one tick to spare.
            gaps_ms = np.diff([s.stamp for s in states]) * 1e3
            steps = np.abs(np.diff(applied, axis=0)).max(axis=1)
            bad = np.flatnonzero(steps > np.ceil(gaps_ms) + 1.0 + 1e-6)
            assert not bad.size, [(float(states[i].stamp - t_kill), float(gaps_ms[i]),
                                   applied[i].round(2).tolist(),
                                   applied[i + 1].round(2).tolist(), states[i].holding,
                                   states[i + 1].holding) for i in bad[:3]]
            assert services["franka"].alive()
        finally:
            if mon is not None:
                mon.close()
            watch.close()


def test_the_safe_start_and_bad_input_on_every_driver_topic(tmp_path):
    # No friction feedforward: franky then applies exactly what the driver sends.
    with franka_cell(tmp_path, "standalone", standalone_controller=False,
                     friction="none") as (session, topics, services, bus):
        watch = Watch(session, topics)
        try:
            # BLOCK: each message of this script must arrive, however fast it is sent.
            pubs = {key: session.declare_publisher(
                getattr(topics, key), congestion_control=zenoh.CongestionControl.BLOCK)
                for key in ("torque_command", "gripper_command", "robot_request",
                            "diagnostics")}
            assert wait_until(lambda: len(watch.states) > 10, 10.0)
            good = {
                "torque_command": m.TorqueCommand(stamp=1.0, seq=1, tau=np.zeros(7)),
                "gripper_command": m.GripperCommand(stamp=1.0, seq=1, action="move",
                                                    width=0.04, speed=0.05, force=10.0),
                "robot_request": m.RobotRequest(stamp=1.0, action="recover",
                                                requested_by="test"),
                "diagnostics": m.ControllerDiagnostics.decode(_diagnostics(0.1)),
            }
            bad = {key: [p for p in bad_payloads(msg) if _invalid(type(msg), p)]
                   for key, msg in good.items()}
            for key, payloads in bad.items():
                for payload in payloads:
                    pubs[key].put(payload)

            def command(tau):
                return lambda: m.TorqueCommand(stamp=time.time(), seq=watch.states[-1].seq,
                                               tau=tau).encode()

            def energy(joules):
                return _diagnostics(joules)

            # Too much stored energy: refused, saying how much over.
            pubs["diagnostics"].put(energy(8.0))
            time.sleep(0.05)  # two publishers: Zenoh orders neither against the other
            _send_for(pubs["torque_command"], command(np.zeros(7)), 0.1)
            refused = watch.wait_for("start_refused", 5.0)
            assert "virtual energy at start 8.00 J exceeds the bound 5.00 J by 3.00 J" \
                in refused.detail
            # Too large a first torque: refused, naming the joint. (The zero commands go
            # stale first, and the large ones are there before the energy drops.)
            time.sleep(0.05)
            big = np.array([0.0, 35.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            _send_for(pubs["torque_command"], command(big), 0.05)
            pubs["diagnostics"].put(energy(0.1))
            time.sleep(0.05)
            _send_for(pubs["torque_command"], command(big), 0.1)
            assert wait_until(lambda: any("35.00 Nm at joint 2" in e.detail
                                          for e in watch.events), 5.0), watch.codes()
            assert watch.event("torque_enabled") is None
            assert all(not s.tau.any() for s in watch.states)  # no torque went out
            # Within bounds: enabled, and the torque ramps in from zero.
            small = np.array([0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
            for _ in range(3):
                pubs["diagnostics"].put(energy(0.1))
                _send_for(pubs["torque_command"], command(small), 0.1)
            enabled = watch.wait_for("torque_enabled", 5.0)
            _send_for(pubs["torque_command"], command(small), 0.8)
            states = watch.since(enabled.stamp)
            after = np.array([s.tau[1] for s in states])
            assert after[0] < 0.05  # the first tick does not jump
            assert np.all(np.diff(after) >= -1e-9)  # a ramp, not an overshoot
            reached = next(s.stamp for s in states if s.tau[1] >= 1.9)
            assert reached - enabled.stamp >= 0.3  # over the 0.5 s ramp, not at 1 Nm/tick
            assert after[-1] == pytest.approx(2.0, abs=0.05)
            _hand_commands_reach_franky_sims_hand(watch, pubs["gripper_command"])
            for key in ("torque_command", "gripper_command", "robot_request", "diagnostics"):
                assert watch.counter("franka", f"rejected.{key}") >= len(bad[key]), key
            assert services["franka"].alive()
        finally:
            watch.close()


def _hand_commands_reach_franky_sims_hand(watch: Watch, pub) -> None:
    """move, grasp and stop, as libfranka's gripper takes them, and its report back."""

    def send(seq, action, width, speed=0.05, force=0.0, eps=0.005):
        pub.put(m.GripperCommand(stamp=time.time(), seq=seq, action=action, width=width,
                                 speed=speed, force=force, epsilon_inner=eps,
                                 epsilon_outer=eps).encode())

    send(11, "move", 0.04)
    assert wait_until(lambda: (g := watch.hand_now()) is not None and g.command_seq == 11
                      and g.action == "idle" and abs(g.width - 0.04) < 0.002, 10.0), \
        watch.hand_now()
    # franky-sim's grasp closes to the width asked (a real hand closes until it meets
    # something): here it ends at 3 cm and reports the grasp held.
    send(12, "grasp", 0.03, force=20.0)
    assert wait_until(lambda: watch.hand_now().command_seq == 12
                      and watch.hand_now().action == "idle", 10.0), watch.hand_now()
    assert watch.hand_now().grasped and abs(watch.hand_now().width - 0.03) < 0.005
    # A stop while the hand opens: it stays where it was stopped. (Slowly, 2.5 s for the
    # move: on a loaded machine the stop took up to 0.7 s to land.)
    send(13, "move", 0.08, speed=0.02)
    assert wait_until(lambda: watch.hand_now().action == "move"
                      and watch.hand_now().width > 0.04, 5.0), watch.hand_now()
    send(14, "stop", 0.0)
    assert wait_until(lambda: watch.hand_now().command_seq == 14
                      and watch.hand_now().action == "idle", 5.0), watch.hand_now()
    stopped = watch.hand_now().width
    time.sleep(0.5)
    assert stopped < 0.075 and abs(watch.hand_now().width - stopped) < 0.003


def _invalid(msg_type, payload: bytes) -> bool:
    try:
        msg_type.decode(payload)
    except m.MessageError:
        return True
    return False


def _diagnostics(energy: float) -> bytes:
    layout = table.tick_layout()
    return table.diagnostics(
        layout, table.buffer(layout, energy=energy), stamp=time.time(), seq=0,
        tau=np.zeros(7), alpha=0.1, compute_us=10.0, tracking=True, clipped=False).encode()
