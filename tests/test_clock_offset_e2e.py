"""A realtime handover across two clocks: the laptop side (the headset bridge) runs 3 s
ahead of the robot side, then 3 s behind (libfaketime shifts its clock, as a laptop
without NTP would be), while simbot hosts the controller (or, once, the standalone
controller service drives it) and the gripper module runs beside it. The handover
succeeds either way; the robot side's estimate of the bridge's clock is within
milliseconds of the true offset; and once the bridge is killed, the robot side treats its
last target as stale: the controller holds (no tracking, stale ticks counted) and the
gripper module sees no hand.
"""

from __future__ import annotations

import glob
import json
import re
import statistics
import threading
import time
import uuid

import pytest

from handover.procs import (
    ServiceGroup,
    free_port,
    free_udp_port,
    wait_for_listener,
    wait_until,
)
from shared import messages as m
from shared.bus import BusConfig, open_session
from shared.pairing import preshared_pair
from shared.params import load_profile

pytestmark = pytest.mark.e2e

OFFSET_S = 3.0
PROFILE = "authoritative"


def libfaketime() -> str | None:
    """Debian's libfaketime (apt-get install faketime; scripts/setup installs it)."""
    for pattern in ("/usr/lib/*/faketime/libfaketime.so.1", "/usr/lib/faketime/libfaketime.so.1",
                    "/usr/local/lib/faketime/libfaketime.so.1"):
        found = sorted(glob.glob(pattern))
        if found:
            return found[0]
    return None


class Watch:
    """What the test session hears: the bridge's stamps against the test's wall clock,
    and the controller's and gripper module's views by the stamps of the robot ticks they
    answer (the robot side's clock, the test's wall clock within milliseconds: neither
    is faked). By stamp, not by receipt: a status can arrive late (a queued transport,
    a standalone controller working through the joint states it fell behind on), and
    still answer a tick from before the target aged."""

    def __init__(self, session, topics) -> None:
        self.lock = threading.Lock()
        self.target_skew: list[float] = []  # HandTarget stamp - our wall clock on receipt
        self.status: list[tuple[float, bool]] = []  # (stamp, tracking)
        self.module: list[tuple[float, bool, str]] = []  # (stamp, hand_tracked, phase)
        self.outcome: m.HandoverOutcome | None = None
        self.health: dict[str, dict] = {}
        self.events: list[m.Event] = []
        on = session.declare_subscriber
        self.subs = [
            on(topics.hand_target, self._on_target),
            on(topics.control_status, self._on_status),
            on(topics.gripper_module_state, self._on_module),
            on(topics.handover_outcome, self._on_outcome),
            on(topics.health("controller"), self._on_health),
            on(topics.events("controller"), self._on_event),
        ]

    def _on_target(self, sample) -> None:
        msg = m.HandTarget.decode(sample.payload.to_bytes())
        with self.lock:
            self.target_skew.append(msg.stamp - time.time())

    def _on_status(self, sample) -> None:
        msg = m.ControlStatus.decode(sample.payload.to_bytes())
        with self.lock:
            self.status.append((msg.stamp, msg.tracking))

    def _on_module(self, sample) -> None:
        msg = m.GripperModuleState.decode(sample.payload.to_bytes())
        with self.lock:
            self.module.append((msg.stamp, msg.hand_tracked, msg.phase))

    def _on_outcome(self, sample) -> None:
        with self.lock:
            self.outcome = m.HandoverOutcome.decode(sample.payload.to_bytes())

    def _on_health(self, sample) -> None:
        with self.lock:
            self.health = dict(m.ServiceHealth.decode(sample.payload.to_bytes()).counters)

    def _on_event(self, sample) -> None:
        with self.lock:
            self.events.append(m.Event.decode(sample.payload.to_bytes()))

    def tracking_since(self, t: float) -> list[bool]:
        """The controller's tracking flags of the ticks stamped at or after t (wall s)."""
        with self.lock:
            return [tracking for at, tracking in self.status if at >= t]

    def hand_since(self, t: float) -> list[bool]:
        """The gripper module's hand flags of the ticks stamped at or after t (wall s)."""
        with self.lock:
            return [tracked for at, tracked, _ in self.module if at >= t]

    def stale_ticks(self) -> int:
        with self.lock:
            return int(self.health.get("stale_target_ticks", 0))

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


@pytest.mark.parametrize("offset_s, controller", [
    (OFFSET_S, "hosted"), (-OFFSET_S, "hosted"), (OFFSET_S, "standalone")],
    ids=["bridge-ahead", "bridge-behind", "bridge-ahead-standalone"])
def test_a_handover_succeeds_with_the_bridge_3s_off_and_its_silence_is_still_stale(
        tmp_path, offset_s, controller):
    lib = libfaketime()
    if lib is None:
        pytest.skip("libfaketime is missing (apt-get install faketime; scripts/setup)")
    timeout_s = load_profile(PROFILE).controller.target_timeout_s
    endpoint, udp = f"tcp/127.0.0.1:{free_port()}", free_udp_port()
    bus = BusConfig(mode="client", connect=(endpoint,),
                    prefix=f"handover/test/{uuid.uuid4().hex[:10]}")
    common = ["--prefix", bus.prefix, "--log-level", "INFO", "--timing", "realtime"]
    client = common + ["--mode", "client", "--connect", endpoint]
    pairing, key = tmp_path / "pairing.json", tmp_path / "headset.key"
    preshared_pair(pairing, key, "simulated-headset")
    stats = tmp_path / "stats.json"  # the process hosting the controller's
    hosted = controller == "hosted"
    laptop = {"LD_PRELOAD": lib, "FAKETIME": f"{offset_s:+.0f}s"}
    with ServiceGroup() as group:
        group.start("simbot", "handover.hosted",
                    common + ["--mode", "router", "--listen", endpoint, "--human",
                              "cardboard_box", "--motion", "translation", "--seed", "1",
                              "--headset-udp", f"127.0.0.1:{udp}", "--headset-key", str(key)]
                    + (["--controller", "hosted", "--profile", PROFILE, "--stats-json",
                        str(stats)] if hosted else
                       # The standalone controller's late commands on this 2-core VM turn
                       # the wrist past the Franka's reflex in about a third of runs (an
                       # open problem, docs/safety.md); this test is about the clocks.
                       ["--no-reflexes"]), tmp_path)
        bridge = group.start("bridge", "services.headset_bridge.service",
                             client + ["--udp", f"127.0.0.1:{udp}", "--object",
                                       "cardboard_box", "--wait", "sleep", "--pairing",
                                       str(pairing)], tmp_path, env=laptop)
        if not hosted:
            group.start("controller", "services.controller.service",
                        client + ["--profile", PROFILE, "--stats-json", str(stats)], tmp_path)
        group.start("gripper", "services.gripper.service",
                    client + ["--profile", PROFILE, "--wait", "sleep"], tmp_path)
        wait_for_listener(group, endpoint)
        with open_session(bus) as session:
            watch = Watch(session, bus.topics)
            try:
                # The bridge's clock really is off: its stamps against ours.
                assert wait_until(lambda: len(watch.target_skew) >= 50, 60.0), \
                    bridge.tail()
                skew = statistics.median(watch.target_skew)
                assert skew == pytest.approx(offset_s, abs=0.2), skew

                def decided() -> bool:
                    group.check_alive()
                    return watch.outcome is not None

                assert wait_until(decided, 120.0, poll_s=0.05)
                assert watch.outcome.success, watch.outcome
                t_a = watch.outcome.t_a
                now = time.time()
                assert wait_until(lambda: len(watch.tracking_since(now)) >= 100
                                  and len(watch.hand_since(now)) >= 100, 5.0)
                # Tracking before the kill (a standalone loop on a loaded VM may see a
                # target late now and then: a few ticks, not the steady state).
                before = watch.tracking_since(now)
                assert sum(before) >= 0.9 * len(before), "not tracking before the kill"
                hand_before = watch.hand_since(now)
                assert sum(hand_before) >= 0.9 * len(hand_before), "no hand before the kill"
                stale_before = watch.stale_ticks()

                # The laptop side dies: its last target must age on the robot's clock.
                bridge.kill()
                killed = time.time()
                after = killed + timeout_s + 0.1  # ticks stamped from then on
                # Half a second of them, however late they arrive.
                assert wait_until(lambda: watch.tracking_since(after + 0.5)
                                  and watch.hand_since(after + 0.5), 10.0)
                tracking, hand = watch.tracking_since(after), watch.hand_since(after)
                assert tracking and not any(tracking), "the controller still tracks"
                assert hand and not any(hand), "the gripper module still sees a hand"
                assert wait_until(lambda: watch.stale_ticks() > stale_before + 100, 5.0), \
                    watch.health
                events = [e.detail for e in watch.events if e.code == "clock_offset"]
            finally:
                watch.close()
    estimate = json.loads(stats.read_text())
    estimate = (estimate["controller"] if hosted else estimate)["target_clock_offset_s"]
    error_ms = (estimate + offset_s) * 1e3  # the robot's clock minus the bridge's, less the offset
    reported = [float(re.search(r"reads ([+-][0-9.]+) s", d).group(1)) for d in events]
    print(f"\nbridge {offset_s:+.0f} s, {controller} controller: handover t_a {t_a:.2f} s; "
          f"offset estimate {-estimate:+.4f} s, error {error_ms:.2f} ms; skew seen by the "
          f"test {skew:+.4f} s; clock_offset events {reported}")
    if hosted:
        assert 0.0 <= error_ms < 20.0  # the fastest crossing, never negative
        assert reported and reported[0] == pytest.approx(offset_s, abs=0.05)
    else:  # two estimates (the bridge's and the robot's clock), two crossings
        assert abs(error_ms) < 20.0
