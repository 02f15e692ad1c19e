"""`handover run`: the deployments start their services as plain processes, and Ctrl-C
stops every one of them; none is left behind."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from handover.procs import REPO_ROOT, free_port
from handover.view import summarize
from services.recorder import layout as L
from services.recorder.segments import read_index
from tests.cell import children, interrupt_group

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


@pytest.fixture(scope="module")
def realtime_session(tmp_path_factory):
    """A realtime sim session of one handover, recorded: (its recording, start, end)."""
    logs = tmp_path_factory.mktemp("realtime")
    t0 = time.time()
    subprocess.run([sys.executable, "-m", "handover", "run", "sim", "--handovers", "1",
                    "--duration", "15", "--logs", str(logs)], cwd=REPO_ROOT, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=120)
    return logs / "recording", t0, time.time()


def test_a_realtime_session_is_recorded_on_the_wall_clock(realtime_session):
    """Every row of a realtime sim session's segments, the simulated person's verdict and
    the recorder's own counters included, is on the wall clock of the session (a row
    stamped with the simulation's time, or with none, would sit in 1970)."""
    recording, t0, t1 = realtime_session
    segments = read_index(recording)
    assert "success" in [s.outcome for s in segments], segments
    for segment in segments:
        spans = wall_times(recording / segment.file)
        assert L.TORQUE_APPLIED in spans and f"{L.COUNTERS}/recorder/total" in spans
        if segment.outcome == "success":
            assert L.OUTCOME in spans and L.EVENTS in spans
        off = {e: s for e, s in spans.items() if s[0] < t0 or s[1] > t1}
        assert not off, (segment.file, off)


# What a person reads first in the layout at 1280x800 (as Tesseract reads it, lower case,
# letters only): the tabs, the story's plot titles, a legend, the event log.
LEGIBLE = ["scene", "handover", "forcesandtorques", "health", "grippermodulephase",
           "distancesm", "handspeed", "alpham", "activationthreshold", "events"]


def screen_words(path) -> str:
    """The screenshot's text as Tesseract reads it, in grey at twice its size (it reads
    the viewer's small type best so): lower-case letters."""
    from PIL import Image, ImageOps

    big = path.with_suffix(".x2.png")
    with Image.open(path) as im:
        ImageOps.grayscale(im.resize((im.width * 2, im.height * 2), Image.LANCZOS)).save(big)
    text = subprocess.run(["tesseract", str(big), "-"], capture_output=True, text=True,
                          check=True).stdout
    return "".join(c for c in text.lower() if c.isalpha())


def wait_listening(port: int, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            return
        except OSError:
            assert proc.poll() is None, proc.stdout.read()
            assert time.monotonic() < deadline, f"nothing listens on {port}"
            time.sleep(0.2)


def test_the_recordings_layout_reads_at_a_glance_in_a_browser(realtime_session):
    """`handover view DIR --last --web` in headless Chromium at 1280x800: the layout file
    applies (its tabs, plot titles and legends are on the screen, legible enough for OCR),
    the viewer's own panels folded away, and the time axis on the session's clock (no
    1970). The screenshot is kept (out/test-artifacts/recording-layout.png)."""
    from playwright.sync_api import sync_playwright

    from tests.headset_page import CHROMIUM_FLAGS, chromium

    recording, _, _ = realtime_session
    web, grpc = free_port(), free_port()
    artifacts = REPO_ROOT / "out" / "test-artifacts"
    artifacts.mkdir(parents=True, exist_ok=True)
    shot = artifacts / "recording-layout.png"
    viewer = subprocess.Popen([sys.executable, "-m", "handover", "view", str(recording),
                               "--last", "--web", "--web-port", str(web), "--grpc-port",
                               str(grpc)], cwd=REPO_ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, start_new_session=True,
                              env=dict(os.environ, BROWSER="true"))
    try:
        wait_listening(web, viewer)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium(), args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp://127.0.0.1:{grpc}/proxy",
                      timeout=180_000)
            # The viewer compiles its WebAssembly and draws in software here: a minute or two.
            # Each word read on one screenshot at least (the screen holds still; OCR does not).
            deadline, missing, words = time.monotonic() + 240, LEGIBLE, ""
            while missing and time.monotonic() < deadline:
                time.sleep(5)
                page.screenshot(path=str(shot))
                read = screen_words(shot)
                words += " " + read
                missing = [w for w in missing if w not in read]
            browser.close()
    finally:
        interrupt_group(viewer)
    assert not missing, f"not on the screen ({shot}): {missing}; read: {words}"
    assert "selection" not in read and "blueprint" not in read, read  # panels folded
    assert "1970" not in subprocess.run(["tesseract", str(shot), "-"], capture_output=True,
                                        text=True).stdout
