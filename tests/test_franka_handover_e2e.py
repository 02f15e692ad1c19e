"""A whole handover against franky-sim's arm and hand.

Real: franky-sim's FR3 and Franka Hand behind the real robot's network protocol (MuJoCo,
its own joint friction and armature), franky-control's 1 kHz loop, the Franka driver with
the controller stack in its loop, the headset bridge, the gripper module, Zenoh between
real processes. The hand's grasp is franky-sim's: its fingers close on the catalog
object, which tests/franky_scene.py puts into franky-sim's scene where the person holds
it, and its hand reports the width and whether the grasp holds.
Bridged: the person and the headset. simbot --follow sets its own FR3 from the driver's
joint states and hand width every tick and runs the simulated person, the headset (UDP
frames to the bridge) and the HandoverSim judge around it; it publishes where the palm
truly is, and franky-sim's copy of the object, welded to a palm there, moves with it (a
still, a translated and a rotated hand) until the person lets go.
"""

from __future__ import annotations

import threading
import uuid

import pytest

from handover.episode import run_episode
from handover.procs import ServiceGroup, free_port, free_udp_port, wait_for_listener, wait_until
from handover.reach import FRANKY_SIM_PORT, loopback_host
from shared import messages as m
from shared.bus import BusConfig, open_session
from shared.catalog import lookup
from shared.pairing import preshared_pair

pytestmark = pytest.mark.e2e


@pytest.fixture(autouse=True)
def _franky():
    """franky-control and franky-sim are real parts: missing, each test here skips (and
    fails under --skips-fail), the rest of the suite still runs."""
    pytest.importorskip("franky")
    pytest.importorskip("franky_sim")
OBJECT, SEED = "cardboard_box", 0


def one_handover(tmp_path, motion: str):
    """One handover against franky-sim: (simbot's verdict, franky-sim's hand reports,
    the event codes)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    endpoint, udp = f"tcp/127.0.0.1:{free_port()}", free_udp_port()
    bus = BusConfig(mode="client", connect=(endpoint,),
                    prefix=f"handover/test/{uuid.uuid4().hex[:10]}")
    common = ["--prefix", bus.prefix, "--log-level", "INFO"]
    client = common + ["--mode", "client", "--connect", endpoint]
    fr3 = ["--robot", "fr3"]
    lock = threading.Lock()
    outcomes: list[m.HandoverOutcome] = []
    hand: list[m.GripperState] = []
    events: list[str] = []

    def on(kind, sink):
        def handler(sample):
            msg = kind.decode(sample.payload.to_bytes())
            with lock:
                sink.append(msg)
        return handler

    with ServiceGroup() as sim:
        host = loopback_host()
        sim.start("franky-scene", "tests.franky_scene",
                  ["--hostname", host, "--object", OBJECT, "--connect", endpoint,
                   "--prefix", bus.prefix], tmp_path)
        wait_for_listener(sim, f"tcp/{host}:{FRANKY_SIM_PORT}")
        with ServiceGroup() as group:
            group.start("franka", "handover.driver",
                        common + fr3 + ["--mode", "router", "--listen", endpoint,
                                        "--fci-host", host,
                                  "--friction", "franky-sim", "--controller", "hosted"],
                        tmp_path)
            wait_for_listener(group, endpoint)
            with open_session(bus) as session:
                subs = [session.declare_subscriber(bus.topics.handover_outcome,
                                                   on(m.HandoverOutcome, outcomes)),
                        session.declare_subscriber(bus.topics.gripper_state,
                                                   on(m.GripperState, hand)),
                        session.declare_subscriber(
                            bus.topics.events("*"),
                            lambda s: events.append(m.Event.decode(s.payload.to_bytes()).code))]
                # The robot is enabled first; then the person comes (the safe start
                # refuses torque with a target already pulling the arm).
                modes: list[str] = []
                subs.append(session.declare_subscriber(
                    bus.topics.robot_info,
                    lambda s: modes.append(m.RobotInfo.decode(s.payload.to_bytes()).mode)))
                assert wait_until(lambda: "running" in modes, 20.0), (modes, events)
                store, key = tmp_path / "pairing.json", tmp_path / "headset.key"
                preshared_pair(store, key, "simulated-headset")
                # The bridge up first, its headset port bound: simbot's sending socket takes
                # an ephemeral port, which could otherwise be that one (it was, once).
                group.start("bridge", "services.headset_bridge.service",
                            client + ["--udp", f"127.0.0.1:{udp}", "--object", OBJECT,
                                      "--pairing", str(store)], tmp_path)
                log = tmp_path / "bridge.log"
                assert wait_until(lambda: "headset_bridge up" in (
                    log.read_text() if log.exists() else ""), 30.0), "the bridge never came up"
                group.start("simbot", "handover.hosted",
                            client + fr3 + ["--timing", "realtime", "--follow",
                                            "--human", OBJECT,
                                      "--motion", motion, "--seed", str(SEED),
                                      "--headset-udp", f"127.0.0.1:{udp}",
                                      "--headset-key", str(key)], tmp_path)
                group.start("gripper", "services.gripper.service",
                            client + ["--timing", "realtime"], tmp_path)

                def decided() -> bool:
                    group.check_alive()
                    return bool(outcomes)

                assert wait_until(decided, 60.0, poll_s=0.05), f"no verdict; events {events}"
                # The judge's verdict can come before franky-sim's hand has reported the
                # grasp (at its own rate, once its grasp motion ends): wait for it a while.
                def grasped() -> bool:
                    with lock:
                        return any(g.grasped for g in hand)

                wait_until(grasped, 3.0, poll_s=0.05)
                for sub in subs:
                    sub.undeclare()
    return outcomes[0], hand, events


# simbot's judge sees franky-sim's fingers through a mirror: the arm and the fingers set
# to franky-sim's; the object at simbot's palm until the person lets go, then carried with
# the fingers as franky-sim's hand carries its own (simbot.person's `follows_fingers`).
# Before that, the mirror's object stayed at the palm: in two of five CI rehearsals
# (rotation, a grasp off the box's centre after a sideways back-off) franky-sim's fingers
# moved its box as the person let go, simbot's stayed put, one pad clear, and the judge
# timed out though franky-sim's hand held the box.
@pytest.mark.parametrize("motion", ["still", "translation", "rotation"])
def test_a_handover_against_franky_sims_arm_and_hand(tmp_path, motion):
    outcome, hand, events = one_handover(tmp_path, motion)
    assert outcome.success, f"{outcome.failure} at t_a {outcome.t_a}; events {events}"
    assert 0.0 < outcome.t_a < 13.0
    # franky-sim's own hand closed on the object and says the grasp holds.
    obj = lookup(OBJECT)
    held = [g for g in hand if g.grasped]
    assert held, "franky-sim's hand never reported a grasp"
    assert abs(held[-1].width - 2 * obj.size[0]) < 0.005  # the box's 5 cm side
    assert "watchdog_hold" not in events and "torque_watchdog" not in events

    # The same object and seed succeed on simbot's own FR3 (the episode: the services'
    # cores in one process, the same handover to the tick as the lockstep services,
    # tests/test_episode_matches_services.py).
    sim_run = run_episode(OBJECT, motion, SEED, robot="fr3")
    assert sim_run.success, sim_run
