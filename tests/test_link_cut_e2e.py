"""The robot-laptop link cut for 2 s during a handover, on two "machines" (network
namespaces joined by a veth pair, `ip link set DEV down`): the robot holds (the arm
brakes and comes to rest, nobody is touched), then resumes when the link heals and the
handover completes, without restarting anything."""

from __future__ import annotations

import sys
import time
import uuid

import pytest

from handover.demo import WAIT
from handover.procs import ServiceGroup, free_port, free_udp_port, wait_for_listener, wait_until
from shared.bus import BusConfig, open_session
from shared.pairing import preshared_pair
from tests import netns
from tests.live_cell import PROFILE, Observer

pytestmark = [pytest.mark.e2e,
              pytest.mark.skipif(netns.available() is not None,
                                 reason=str(netns.available()))]

CUT_S = 2.0
APPROACH_S = 0.4  # after arming: the arm is on its way (a still hand takes ~2.5 s)
MOVING_M_S = 0.03  # the gripper's speed at the cut: the approach is under way


def in_ns(namespace: str, module: str, args: list[str]) -> tuple[str, list[str]]:
    return "tests.in_netns", [namespace, module, *args]


def test_a_two_second_link_cut_holds_the_robot_and_the_handover_resumes(tmp_path):
    port, udp = free_port(), free_udp_port()
    prefix = f"handover/test/{uuid.uuid4().hex[:10]}"
    store, key = tmp_path / "pairing.json", tmp_path / "headset.key"
    preshared_pair(store, key, "simulated-headset")
    common = ["--prefix", prefix, "--log-level", "INFO", "--timing", "realtime"]
    with netns.TwoMachines() as machines, ServiceGroup() as group:
        group.start("simbot", *in_ns(machines.robot, "handover.hosted", common + [
            "--mode", "router", "--listen", f"tcp/0.0.0.0:{port}", "--human",
            "cardboard_box", "--motion", "still", "--seed", "1", "--headset-udp",
            f"{machines.laptop_ip}:{udp}", "--headset-key", str(key), "--controller", "hosted",
            "--profile", PROFILE, "--rt-priority", "80"]), tmp_path)
        group.start("gripper", *in_ns(machines.robot, "services.gripper.service", common + [
            "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}", "--profile", PROFILE,
            "--wait", WAIT]), tmp_path)
        group.start("bridge", *in_ns(machines.laptop, "services.headset_bridge.service",
                                     common + ["--mode", "client", "--connect",
                                               f"tcp/{machines.robot_ip}:{port}", "--udp",
                                               f"{machines.laptop_ip}:{udp}", "--object",
                                               "cardboard_box", "--wait", WAIT,
                                               "--pairing", str(store)]), tmp_path)
        watch = f"tcp/{machines.watch_robot_ip}:{port}"
        wait_for_listener(group, watch)
        bus = BusConfig(mode="client", connect=(watch,), prefix=prefix)
        with open_session(bus) as session:
            obs = Observer(session, bus.topics)

            def armed() -> bool:  # the controller took the hand: the approach begins
                group.check_alive()
                return "armed" in obs.codes()

            assert wait_until(armed, 60.0, 0.01), "the controller never armed"
            time.sleep(APPROACH_S)  # well into the approach, far from the grasp
            t_cut = time.monotonic()
            machines.cut()
            time.sleep(CUT_S)
            machines.heal()
            speeds = obs.gripper_speeds(t_cut - 0.1)
            # The arm was on its way when the link went (a hold of an arm at rest shows
            # nothing): the speeds received around the cut, before the brake (0.15 s).
            at_cut = max((v for t, v in speeds if t <= t_cut + 0.05), default=0.0)
            assert at_cut > MOVING_M_S, f"the arm was at {at_cut * 100:.1f} cm/s at the cut"
            held = [v for t, v in speeds if t_cut + 0.6 <= t <= t_cut + CUT_S]
            assert held and max(held) < 0.01, \
                f"the arm moved {max(held, default=0) * 100:.1f} cm/s while the link was down"
            assert obs.outcome_count() == 0, "a verdict while the link was down"
            assert wait_until(lambda: obs.outcome_count() > 0, 40.0, 0.05), "no verdict"
            outcome = obs.outcomes[0]
            stale = obs.counter("controller", "stale_target_ticks")
            codes = obs.codes()
            obs.close()
        group.check_alive()  # nothing died or was restarted
    print(f"cut at {at_cut * 100:.1f} cm/s; held below {max(held) * 100:.2f} cm/s; "
          f"{stale} stale ticks; outcome {outcome}", file=sys.stderr)
    assert outcome.success, outcome
    assert "target_stale" in codes  # the controller saw the silence and braked
