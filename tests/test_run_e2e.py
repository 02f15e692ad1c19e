"""`handover run`: the deployments start their services as plain processes, and Ctrl-C
stops every one of them; none is left behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from handover.procs import REPO_ROOT
from handover.view import summarize
from services.recorder import layout as L
from services.recorder.segments import read_index
from tests.cell import children

pytestmark = pytest.mark.e2e


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead but not yet reaped by its parent; /proc says which.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("controller, names", [
    ("hosted", ("simbot", "gripper", "recorder")),  # the controller runs inside simbot
    ("standalone", ("simbot", "controller", "gripper", "recorder")),
])
def test_ctrl_c_stops_every_service_of_the_robot_deployment(tmp_path, controller, names):
    run = subprocess.Popen([sys.executable, "-m", "handover", "run", "robot", "--logs",
                            str(tmp_path), "--controller", controller], cwd=REPO_ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        while len(children(run.pid)) < len(names) and time.monotonic() < deadline:
            time.sleep(0.2)
        services = children(run.pid)
        assert len(services) == len(names), f"{names} should be running"
        for name in ("recorder", "simbot"):  # simbot's loop starts once it is up
            log = tmp_path / f"{name}.log"
            while f"{name} up" not in (log.read_text() if log.exists() else ""):
                assert time.monotonic() < deadline, f"{name} never came up"
                time.sleep(0.2)
        time.sleep(1.0)
        assert run.poll() is None, run.stdout.read()
        run.send_signal(signal.SIGINT)
        assert run.wait(timeout=30) == 0
    finally:
        if run.poll() is None:
            run.kill()
    assert not [p for p in services if alive(p)]
    assert "all services stopped" in run.stdout.read()
    for name in names:
        assert (tmp_path / f"{name}.log").exists()
    if controller == "hosted":
        assert "hosting the controller" in (tmp_path / "simbot.log").read_text()
    # The recorder closed its segment and indexed it: it reads back, with the robot's
    # 1 kHz torques in it and its arm drawn.
    segments = read_index(tmp_path / "recording")
    assert [s.outcome for s in segments] == ["stopped"]
    rows = summarize(tmp_path / "recording" / segments[0].file)
    assert rows[L.TORQUE_APPLIED] > 300 and rows["/robot/joints/panda_joint1"] > 0


def wall_times(path) -> dict[str, tuple[float, float]]:
    """The first and last wall_time (epoch s) of each entity's rows in a recording."""
    import rerun.chunk as rc

    spans: dict[str, tuple[float, float]] = {}
    for chunk in rc.RrdReader(path).stream():
        if chunk.is_static or "wall_time" not in chunk.timeline_names:
            continue
        t = chunk.to_record_batch().column("wall_time").cast("int64").to_numpy() * 1e-9
        lo, hi = spans.get(chunk.entity_path, (t.min(), t.max()))
        spans[chunk.entity_path] = (min(lo, t.min()), max(hi, t.max()))
    return spans


def test_a_realtime_session_is_recorded_on_the_wall_clock(tmp_path):
    """Every row of a realtime sim session's segments, the simulated person's verdict and
    the recorder's own counters included, is on the wall clock of the session (a row
    stamped with the simulation's time, or with none, would sit in 1970)."""
    t0 = time.time()
    subprocess.run([sys.executable, "-m", "handover", "run", "sim", "--handovers", "1",
                    "--duration", "30", "--logs", str(tmp_path)], cwd=REPO_ROOT, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=120)
    t1 = time.time()
    segments = read_index(tmp_path / "recording")
    assert "success" in [s.outcome for s in segments], segments
    for segment in segments:
        spans = wall_times(tmp_path / "recording" / segment.file)
        assert L.TORQUE_APPLIED in spans and f"{L.COUNTERS}/recorder/total" in spans
        if segment.outcome == "success":
            assert L.OUTCOME in spans and L.EVENTS in spans
        off = {e: s for e, s in spans.items() if s[0] < t0 or s[1] > t1}
        assert not off, (segment.file, off)
