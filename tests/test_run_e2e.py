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
