"""A realtime cell for fault and soak tests: every service a real process on loopback.

simbot (the robot, with the controller hosted in its 1 kHz loop and a simulated person who
hands the object over `handovers` times), the headset bridge (the simulated headset paired
with it by a key), the gripper module and, if asked, the recorder. Any service can be
killed and started again as it was; an Observer in the test's own Zenoh session keeps what
the cell publishes.
"""

from __future__ import annotations

import socket
import threading
import time
import uuid
from collections import deque
from pathlib import Path

import numpy as np

from handover.demo import WAIT
from handover.procs import (
    RECORDER_GRACE_S,
    ServiceGroup,
    ServiceProcess,
    free_port,
    free_udp_port,
    wait_for_listener,
    wait_until,
)
from shared import components as table
from shared import messages as m
from shared.bus import BusConfig, open_session
from shared.pairing import preshared_pair

PROFILE = "authoritative"


class LiveCell:
    """Start with `with LiveCell(...) as cell:`; `cell.session`, `cell.topics`,
    `cell.observer`; `kill(name)`, `restart(name)`."""

    def __init__(self, log_dir: Path, handovers: int = 1, obj: str = "cardboard_box",
                 motion: str = "still", seed: int = 1, record: bool = False,
                 host: str = "127.0.0.1", bridge_env: dict | None = None,
                 robot_env: dict | None = None, relay: bool = False,
                 rt_priority: int = 80) -> None:
        """relay: the headset's datagrams pass a relay process that can lose them
        (`lose_headset`). rt_priority: simbot's loop's SCHED_FIFO priority, as
        `handover run` gives it (0: none)."""
        self.log_dir = Path(log_dir)
        self.endpoint = f"tcp/{host}:{free_port()}"
        self.udp = free_udp_port()
        self.bus = BusConfig(mode="client", connect=(self.endpoint,),
                             prefix=f"handover/test/{uuid.uuid4().hex[:10]}")
        self.recording = self.log_dir / "recording" if record else None  # segments
        self.relay_ports = (free_udp_port(), free_udp_port()) if relay else None
        headset_port = self.relay_ports[0] if relay else self.udp
        store, key = self.log_dir / "pairing.json", self.log_dir / "headset.key"
        preshared_pair(store, key, "simulated-headset")
        common = ["--prefix", self.bus.prefix, "--log-level", "INFO", "--timing", "realtime"]
        client = common + ["--mode", "client", "--connect", self.endpoint]
        self.plan: dict[str, tuple[str, list[str], dict | None, float]] = {
            "simbot": ("handover.hosted", common + [
                "--mode", "router", "--listen", self.endpoint, "--human", obj, "--motion",
                motion, "--seed", str(seed), "--handovers", str(handovers),
                "--headset-udp", f"{host}:{headset_port}", "--headset-key", str(key),
                "--controller", "hosted", "--profile", PROFILE, "--rt-priority", str(rt_priority)],
                robot_env, 5.0),
            "bridge": ("services.headset_bridge.service", client + [
                "--udp", f"{host}:{self.udp}", "--object", obj, "--wait", WAIT,
                "--pairing", str(store)], bridge_env, 5.0),
            "gripper": ("services.gripper.service",
                        client + ["--profile", PROFILE, "--wait", WAIT], None, 5.0),
        }
        if record:
            self.plan["recorder"] = ("services.recorder.service", client + [
                "--profile", PROFILE, "--out", str(self.recording)], None, RECORDER_GRACE_S)
        if relay:  # first, so that the headset's first datagram finds it
            self.plan = {"relay": ("tests.headset_relay", [
                str(self.relay_ports[0]), str(self.udp), str(self.relay_ports[1])], None,
                2.0), **self.plan}
        self.group = ServiceGroup()
        self.procs: dict[str, ServiceProcess] = {}
        self.starts: dict[str, int] = {}

    def __enter__(self) -> LiveCell:
        self.group.__enter__()
        try:
            if "relay" in self.plan:
                self.start("relay")
            self.start("simbot")
            wait_for_listener(self.group, self.endpoint)
            self._session_cm = open_session(self.bus)
            self.session = self._session_cm.__enter__()
            self.topics = self.bus.topics
            self.observer = Observer(self.session, self.topics)
            for name in self.plan:
                if name not in ("simbot", "relay"):
                    self.start(name)
        except BaseException:
            self.group.__exit__(None, None, None)
            raise
        return self

    def start(self, name: str) -> ServiceProcess:
        module, args, env, grace = self.plan[name]
        n = self.starts.get(name, 0)
        self.starts[name] = n + 1
        log_name = name if n == 0 else f"{name}.{n}"
        proc = self.group.start(log_name, module, args, self.log_dir, env=env, grace_s=grace)
        self.procs[name] = proc
        return proc

    def kill(self, name: str) -> None:
        """SIGKILL: as in a crash, no clean-up."""
        self.procs[name].kill()
        self.group.services.remove(self.procs[name])

    def restart(self, name: str) -> ServiceProcess:
        return self.start(name)

    def check_alive(self) -> None:
        self.group.check_alive()

    def __exit__(self, *exc) -> None:
        try:
            self.observer.close()
            self._session_cm.__exit__(None, None, None)
        finally:
            self.group.__exit__(None, None, None)

    def lose_headset(self, seconds: float) -> None:
        """The relay drops the headset's datagrams for `seconds` (needs relay=True)."""
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(f"lose {seconds}".encode(), ("127.0.0.1", self.relay_ports[1]))


class Observer:
    """Outcomes, events, health counters, the hand targets' tracking and the gripper's
    motion."""

    def __init__(self, session, topics, history: int = 12_000) -> None:
        self.lock = threading.Lock()
        self.outcomes: list[m.HandoverOutcome] = []
        self.events: list[m.Event] = []
        self.event_receipts: list[float] = []  # time.monotonic() each event arrived
        self.health: dict[str, dict] = {}  # counters, totalled over restarts
        self._bases: dict[str, dict] = {}  # what earlier processes counted
        self._last: dict[str, dict] = {}  # the running process's last report
        self.points: deque = deque(maxlen=history)  # (stamp, receipt, gripper points)
        self.tracking: deque = deque(maxlen=10_000)  # (receipt, the target's tracking)
        self.subs = [
            session.declare_subscriber(topics.handover_outcome, self._outcome),
            session.declare_subscriber(topics.events("*"), self._event),
            session.declare_subscriber(topics.health("*"), self._health),
            session.declare_subscriber(topics.hand_target, self._target),
            # The gripper's motion from the controller's diagnostics (every 10th tick),
            # not the 1 kHz joint states: on two cores the test must not load the cell.
            session.declare_subscriber(topics.diagnostics, self._diagnostics),
        ]

    @staticmethod
    def _decode(kind, sample):
        """The message, or None for what a fuzzer put on the key."""
        try:
            return kind.decode(sample.payload.to_bytes())
        except m.MessageError:
            return None

    def _outcome(self, sample) -> None:
        if (o := self._decode(m.HandoverOutcome, sample)) is not None:
            with self.lock:
                self.outcomes.append(o)

    def _event(self, sample) -> None:
        if (e := self._decode(m.Event, sample)) is not None:
            with self.lock:
                self.events.append(e)
                self.event_receipts.append(time.monotonic())

    def _health(self, sample) -> None:
        if (h := self._decode(m.ServiceHealth, sample)) is not None:
            with self.lock:
                self._count(h.service, h.counters)

    def _count(self, service: str, counters: dict) -> None:
        """Totals over a service's restarts. A restarted service counts from 0 and its
        first reports may lack counters the last one had: either shows a new process,
        whose counts then add to everything the old one reported."""
        last = self._last.get(service, {})
        restarted = any(counters.get(name, 0) < value for name, value in last.items())
        base = self._bases.setdefault(service, {})
        if restarted:
            for name, value in last.items():
                base[name] = base.get(name, 0) + value
        self._last[service] = dict(counters)
        self.health[service] = {name: base.get(name, 0) + counters.get(name, 0)
                                for name in base.keys() | counters.keys()}

    def _target(self, sample) -> None:
        if (t := self._decode(m.HandTarget, sample)) is not None:
            self.tracking.append((time.monotonic(), t.tracking))

    def untracked_since(self, since: float) -> bool:
        """Did a hand target say "not tracked" after `since` (time.monotonic())?"""
        return any(t >= since and not tracked for t, tracked in list(self.tracking))

    def _diagnostics(self, sample) -> None:
        if (d := self._decode(m.ControllerDiagnostics, sample)) is not None:
            with self.lock:
                points = table.diagnostics_layout(d).view(d.values, "gripper_points")
                self.points.append((d.stamp, time.monotonic(), points.copy()))

    # --- questions -------------------------------------------------------------------

    def outcome_count(self) -> int:
        with self.lock:
            return len(self.outcomes)

    def wait_outcomes(self, n: int, timeout_s: float, cell: LiveCell | None = None) -> bool:
        def enough() -> bool:
            if cell is not None:
                cell.check_alive()
            return self.outcome_count() >= n
        return wait_until(enough, timeout_s, 0.05)

    def counter(self, service: str, name: str) -> int:
        with self.lock:
            return int(self.health.get(service, {}).get(name, 0))

    def codes(self, service: str | None = None) -> list[str]:
        with self.lock:
            return [e.code for e in self.events if service is None or e.source == service]

    def codes_between(self, since: float, until: float) -> list[str]:
        """"source:code" of the events received between two time.monotonic() readings."""
        with self.lock:
            return [f"{e.source}:{e.code}" for e, t in zip(self.events, self.event_receipts)
                    if since <= t <= until]

    def gripper_speeds(self, since: float) -> list[tuple[float, float]]:
        """(receipt time, the fastest gripper point's speed m/s) from the diagnostics
        received since `since` (time.monotonic()), by differences of robot time."""
        samples = []
        with self.lock:
            for s in reversed(self.points):  # newest first: stop at `since`
                if s[1] < since:
                    break
                samples.append(s)
        samples.reverse()
        return [(b[1], float(np.linalg.norm(b[2] - a[2], axis=1).max() / (b[0] - a[0])))
                for a, b in zip(samples, samples[1:]) if b[0] > a[0]]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
