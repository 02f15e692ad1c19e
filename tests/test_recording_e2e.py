"""A recorded session read back with Rerun's own reader: every expected entity holds data,
every 1 kHz stream has one row per tick with none missing; and the recorder survives a
malformed message and a publisher that dies."""

from __future__ import annotations

import json
import re
import time
import uuid

import numpy as np
import pytest
import rerun.chunk as rc
import zenoh

from handover.demo import run_handover
from handover.procs import ServiceGroup, free_port
from handover.view import summarize
from services.recorder import layout as L
from services.recorder.rows import SCENE_HZ
from shared import components as table
from shared import messages as m
from shared.bus import BusConfig, open_session

pytestmark = pytest.mark.e2e

TICK_S = 0.001
# One row per message of these streams: the plots, at full rate.
PER_TICK = [L.TORQUE_APPLIED, L.TORQUE_RATIO, L.PAIR_DISTANCES, L.TICK_LATENCY]
# 1 kHz series kept as steps: a row where the value changes (every tick's value kept).
STEPS = [L.ALPHA_USED, L.CLIPPED, L.MODULE_PHASE, L.HAND_SPEED_BRIDGE, L.ALPHA_COMMANDED,
         L.SHIFT_COMMANDED, L.ACROSS_COMMANDED, L.DEEPER_COMMANDED]
# The 3D scene of the 1 kHz streams, and the robot's external torque, at the rate a
# viewer shows (SCENE_HZ).
SCENE = [f"{L.ROBOT_JOINTS}/{j}" for j in L.ARM_JOINTS + L.FINGER_JOINTS] + [
    L.GRIPPER_POINTS, L.TARGET_POINTS, L.GRASP_TARGET, L.PALM, L.TORQUE_EXTERNAL]
# The controller's diagnostics, every DIAGNOSTICS_EVERY-th tick: its plots as steps, the
# springs and the spheres (scene) at the scene's rate.
DIAGNOSTICS_EVERY = 10
# (every component's declared plots among them: its forces, torques, the energy, ...)
PER_DIAGNOSTICS = [f"/plots/{p.plot}" for p in table.plotted()] + [L.REPULSOR_FORCE]
SCENE_DIAGNOSTICS = [L.SPRINGS, L.REPULSORS]
SOMETIMES = [L.SKELETON_JOINTS, L.SKELETON_BONES, L.PREVIEW, L.OBJECT, L.HAND_SPEED_MODULE,
             L.GRIPPER_WIDTH, L.ACTIVATE_DISTANCE, L.CLOSE_DISTANCE, L.HAND_SPEED_THRESHOLD,
             L.TORQUE_LIMIT, L.CONTACT_TORQUE, L.EVENTS, L.TRANSITIONS, L.COMMANDS, L.OUTCOME,
             f"{L.COUNTERS}/recorder/total", f"{L.COUNTERS}/simbot/total"]
# The recorder's note of a gap in a 1 kHz stream (services/recorder/core.py).
GAP_NOTE = re.compile(r"(?P<kind>\w+): (?P<n>\d+) message\(s\) missing before seq \d+")


def all_sim_times(path, entities: set[str]) -> dict[str, np.ndarray]:
    """The sim_time index (s) of every row of each of `entities`, sorted (one read)."""
    out: dict[str, list] = {e: [] for e in entities}
    for chunk in rc.RrdReader(path).stream():
        if chunk.entity_path in out and not chunk.is_static:
            col = chunk.to_record_batch().column("sim_time")
            out[chunk.entity_path].append(col.cast("int64").to_numpy() * 1e-9)
    return {e: np.sort(np.concatenate(v)) for e, v in out.items() if v}


def scalars(path, entity: str) -> np.ndarray:
    """Every scalar logged on `entity` (one value per row)."""
    out = []
    for chunk in rc.RrdReader(path).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            out += [v[0] for v in chunk.to_record_batch().column("Scalars:scalars").to_pylist()]
    return np.array(out)


def texts(path, entity: str) -> list[str]:
    """Every text logged on `entity`, in the order of the file."""
    out = []
    for chunk in rc.RrdReader(path).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            out += [v[0] for v in chunk.to_record_batch().column("TextLog:text").to_pylist()]
    return out


def test_a_recorded_handover_holds_every_stream_at_full_rate(tmp_path):
    r = run_handover("cardboard_box", "translation", seed=1, profile="authoritative",
                     out=tmp_path, timeout_s=180.0, record=True)
    assert r["success"], r
    rrd = tmp_path / "cardboard_box-translation-1" / "session.rrd"
    rows = summarize(rrd)
    for entity in PER_TICK + STEPS + SCENE + PER_DIAGNOSTICS + SCENE_DIAGNOSTICS + SOMETIMES:
        assert rows.get(entity, 0) > 0, f"{entity} has no data"
    times = all_sim_times(rrd, {L.TORQUE_APPLIED, *STEPS, *PER_DIAGNOSTICS})
    # The robot's torques: one row per 1 ms tick from the first to the last, none missing.
    t = times[L.TORQUE_APPLIED]
    assert t[0] == pytest.approx(0.0, abs=1e-9)
    assert np.allclose(np.diff(t), TICK_S, atol=1e-6), "a joint state is missing"
    assert t[-1] > r["t_a_s"] + 0.5  # through the closing and the success hold
    # Every tick was answered (lockstep), and every answer recorded: the controller's
    # streams have as many rows as the robot's, give or take the tick in flight at the end.
    n = len(t)
    for entity in PER_TICK:
        assert abs(rows[entity] - n) <= 2, (entity, rows[entity], n)
    for entity in STEPS:  # and to the end of the session
        assert rows[entity] <= n + 2 and times[entity][-1] > t[-1] - 1.5, entity
    # The diagnostics, every 10th tick, kept as steps too (a part that holds its value,
    # zero until it acts, costs a row at each change), to the end of the session.
    for entity in PER_DIAGNOSTICS:
        assert rows[entity] <= n / DIAGNOSTICS_EVERY + 2, (entity, rows[entity], n)
        assert times[entity][-1] > t[-1] - 1.5, entity
    # The scene at the viewer's rate (SCENE_HZ rows a simulated second).
    for entity in SCENE + SCENE_DIAGNOSTICS:
        assert abs(rows[entity] - SCENE_HZ * n * TICK_S) <= 3, (entity, rows[entity], n)
    # The recorder's own counters of invalid and missing messages: zero to the end.
    totals = scalars(rrd, f"{L.COUNTERS}/recorder/total")
    assert len(totals) > 2 and not totals.any()
    assert L.RECORDER_LOG not in rows


def test_the_recorder_survives_garbage_and_a_publisher_that_dies(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="router", listen=(endpoint,),
                    prefix=f"handover/test/{uuid.uuid4().hex[:10]}")
    client = ["--prefix", bus.prefix, "--mode", "client", "--connect", endpoint]
    rrd, stats = tmp_path / "s.rrd", tmp_path / "recorder.json"
    with open_session(bus) as session, ServiceGroup() as group:
        topics = bus.topics
        recorder = group.start("recorder", "services.recorder.service",
                               client + ["--timing", "lockstep", "--out", str(rrd),
                                         "--stats-json", str(stats)], tmp_path, grace_s=60)
        # A publisher of its own: simbot in realtime, killed mid-stream.
        simbot = group.start("simbot", "services.simbot.service",
                             client + ["--timing", "realtime"], tmp_path)
        wait_alive(session, topics, "recorder")
        # Killed once its stream flows (a fresh clone compiles simbot's kernels first).
        streamed = session.declare_subscriber(topics.joint_state, zenoh.handlers.RingChannel(1))
        deadline = time.monotonic() + 120.0
        while streamed.try_recv() is None:
            assert time.monotonic() < deadline, "simbot never published"
            time.sleep(0.05)
        block = zenoh.CongestionControl.BLOCK  # every message of the script must arrive
        pub = session.declare_publisher(topics.alpha, congestion_control=block)
        for i in range(50):
            pub.put(m.Alpha(stamp=i * 0.01, alpha=0.001 * i).encode())  # each a change
        session.put(topics.alpha, b"\x93not a message", congestion_control=block)
        session.put(topics.diagnostics, m.Alpha(stamp=0.0, alpha=0.1).encode(),  # wrong type
                    congestion_control=block)
        session.put(topics.joint_state, b"", congestion_control=block)
        time.sleep(1.0)
        simbot.kill()  # SIGKILL mid-stream: no goodbye
        for i in range(50, 100):
            pub.put(m.Alpha(stamp=i * 0.01, alpha=0.001 * i).encode())  # each a change
        time.sleep(1.0)
        assert recorder.alive(), recorder.tail()
        assert recorder.stop() == 0, recorder.tail()
    counters = json.loads(stats.read_text())["counters"]
    assert counters["rejected.alpha"] == 1
    assert counters["rejected.diagnostics"] == 1
    assert counters["rejected.joint_state"] == 1
    assert counters["recorded.alpha"] == 100
    rows = summarize(rrd)
    assert rows[L.ALPHA_COMMANDED] == 100  # every good message before and after
    assert rows[L.TORQUE_APPLIED] > 100  # the dead publisher's 1 kHz stream
    # The recorder's log: each invalid message noted with its key and reason, and each gap
    # in the joint states with the number of messages it lost (the queued transport drops
    # for a subscriber that falls 16 messages behind: this one, starting up on a loaded
    # machine, may); nothing else.
    notes = texts(rrd, L.RECORDER_LOG)
    assert len(notes) == rows[L.RECORDER_LOG]
    invalid = []
    for key in (topics.alpha, topics.diagnostics, topics.joint_state):
        head = f"invalid message #1 on {key}: "
        said = [n for n in notes if n.startswith(head)]
        assert len(said) == 1 and said[0] != head, (key, notes)  # the reason after the key
        invalid += said
    gaps = [GAP_NOTE.fullmatch(n) for n in notes if n not in invalid]
    assert all(gaps), notes  # every other note is a gap's
    assert {g["kind"] for g in gaps} <= {"joint_state"}, notes  # simbot's is the only one
    missed = sum(int(g["n"]) for g in gaps)  # joint states missed, over all the gaps
    assert missed <= 20, f"{missed} joint states missed in {len(gaps)} gaps"
    # The counter says as much, or less: it catches up with the gaps only at the
    # recorder's periodic flushes, so the last gaps may not be in the counts written at exit.
    assert counters.get("missing.joint_state", 0) <= missed


def wait_alive(session, topics, name: str, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not list(session.liveliness().get(topics.alive(name), timeout=0.2)):
        assert time.monotonic() < deadline, f"{name} never came up"
