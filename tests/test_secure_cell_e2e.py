"""The secure cell, end to end: a cell made by `handover certs`, the robot side started by
`handover run robot --secure` (simbot hosting the controller as the TLS router, the
gripper module and the recorder over loopback TLS) and the laptop side by `handover run
laptop --secure` (the bridge), each a real process. Clients of every kind then try the
router at once: the robot's own credentials and the laptop's get in (the laptop only as
far as the access control lets it), and a client without the CA, with a wrong password,
with a certificate of another CA, without a client certificate, or over plain TCP gets
nothing through in either direction."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from handover.certs import FILES
from handover.procs import REPO_ROOT, free_port, free_udp_port, wait_until
from shared import messages as m
from shared.bus import load_bus_config, open_session
from tests.secure_probe import KINDS, PROBE_TAGS, tag_of

pytestmark = pytest.mark.e2e

PROBE_SECONDS = 3.0
REFUSED_WINDOW_S = 6.0  # how long a refused client is given to get anything through


def handover(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "handover", *args], cwd=REPO_ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, **kw)


def stop(proc: subprocess.Popen, grace_s: float = 20.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)  # `handover run` stops its services itself
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def read_json5(path: Path) -> dict:
    """A config `handover certs` wrote: JSON after its // comment lines."""
    return json.loads("".join(line for line in path.read_text().splitlines(True)
                              if not line.lstrip().startswith("//")))


def write_variant(cell: Path, name: str, change) -> Path:
    """The laptop's config with one thing changed, beside it (its file names resolve)."""
    config = read_json5(cell / FILES.laptop_config)
    change(config)
    path = cell / f"{name}.json5"
    path.write_text(json.dumps(config, indent=2))
    return path


def tls(config: dict) -> dict:
    return config["transport"]["link"]["tls"]


@dataclass
class Seen:
    """What the robot-side test session received, from its own zenoh threads."""

    tags: dict[str, set[int]] = field(default_factory=lambda: {k: set() for k in KINDS})
    counts: dict[str, int] = field(default_factory=dict)
    health: dict[str, dict[str, int]] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def count(self, key: str) -> int:
        with self.lock:
            return self.counts.get(key, 0)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    root = tmp_path_factory.mktemp("secure")
    port = free_port()
    prefix = f"handover/test/{uuid.uuid4().hex[:10]}"
    made = {}
    for name in ("cell", "stranger"):  # the stranger: another CA, the same host names
        out = subprocess.run(
            [sys.executable, "-m", "handover", "certs", "--out", str(root / name),
             "--robot-host", "127.0.0.1", "--listen", "127.0.0.1", "--port", str(port),
             "--prefix", prefix], cwd=REPO_ROOT, capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stdout + out.stderr
        made[name] = root / name
    path = made["cell"]
    stranger = made["stranger"]
    robot = handover("run", "robot", "--secure", str(path), "--rt-priority", "0",
                     "--logs", str(root / "robot-logs"))
    laptop = None
    try:
        def router_up() -> bool:
            assert robot.poll() is None, robot.stdout.read()
            with socket.socket() as s:
                return s.connect_ex(("127.0.0.1", port)) == 0

        assert wait_until(router_up, 60, poll_s=0.1), "the router never listened"
        laptop = handover("run", "laptop", "--secure", str(path), "--udp",
                          f"127.0.0.1:{free_udp_port()}", "--no-record",
                          "--logs", str(root / "laptop-logs"))
        seen = Seen()
        bus = load_bus_config(path / FILES.bus,
                              zenoh_config=str(path / FILES.robot_client_config))
        assert bus.prefix == prefix and bus.connect == (f"tls/127.0.0.1:{port}",)
        topics = bus.topics
        with open_session(bus) as session:
            subs = [session.declare_subscriber(topics.everything,
                                               lambda s: _count(seen, str(s.key_expr)))]
            for kind in KINDS:
                subs.append(session.declare_subscriber(
                    getattr(topics, kind),
                    lambda s, kind=kind: _tag(seen, kind, s.payload.to_bytes())))
            subs.append(session.declare_subscriber(
                topics.health("*"), lambda s: _health(seen, s.payload.to_bytes())))
            variants = {
                "no_ca": write_variant(path, "no-ca",
                                       lambda c: tls(c).pop("root_ca_certificate")),
                "wrong_password": write_variant(
                    path, "wrong-password",
                    lambda c: c["transport"]["auth"]["usrpwd"].update(password="guess")),
                "stranger": write_variant(path, "stranger", lambda c: tls(c).update(
                    connect_certificate=str(stranger / FILES.laptop_cert),
                    connect_private_key=str(stranger / FILES.laptop_key))),
                "no_client_certificate": write_variant(
                    path, "no-client-certificate",
                    lambda c: [tls(c).pop(k) for k in ("connect_certificate",
                                                       "connect_private_key",
                                                       "enable_mtls")]),
                "plain_tcp": write_variant(path, "plain-tcp", lambda c: (
                    c["connect"].update(endpoints=[f"tcp/127.0.0.1:{port}"]),
                    c["transport"].pop("link"))),
            }
            yield type("Cell", (), dict(path=path, prefix=prefix, port=port, seen=seen,
                                        session=session, topics=topics, robot=robot,
                                        laptop=laptop, variants=variants))
            for sub in subs:
                sub.undeclare()
    finally:
        if laptop is not None:
            stop(laptop)
        stop(robot)


def _count(seen: Seen, key: str) -> None:
    with seen.lock:
        seen.counts[key] = seen.counts.get(key, 0) + 1


def _tag(seen: Seen, kind: str, payload: bytes) -> None:
    from shared.topics import MESSAGE_TYPES

    tag = tag_of(kind, MESSAGE_TYPES[kind].decode(payload))
    if tag is not None:
        with seen.lock:
            seen.tags[kind].add(tag)


def _health(seen: Seen, payload: bytes) -> None:
    msg = m.ServiceHealth.decode(payload)
    with seen.lock:
        seen.health[msg.service] = dict(msg.counters)


@pytest.fixture(scope="module")
def probes(cell):
    """Every client at once: name -> (tag, [its JSON lines])."""
    plans = {"robot": cell.path / FILES.robot_client_config,
             "laptop": cell.path / FILES.laptop_config, **cell.variants}
    procs = {}
    for i, (name, config) in enumerate(plans.items()):
        tag = PROBE_TAGS + i
        procs[name] = tag, subprocess.Popen(
            [sys.executable, "-m", "tests.secure_probe", "--zenoh-config", str(config),
             "--prefix", cell.prefix, "--tag", str(tag), "--publish", *KINDS,
             "--seconds", str(PROBE_SECONDS)],
            cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
            start_new_session=True)
    deadline = time.monotonic() + 30
    t_refused = time.monotonic() + REFUSED_WINDOW_S
    for name in ("robot", "laptop"):  # these get in, and end by themselves
        procs[name][1].wait(timeout=max(1.0, deadline - time.monotonic()))
    time.sleep(max(0.0, t_refused - time.monotonic()) + 0.5)  # late deliveries land
    results = {}
    for name, (tag, proc) in procs.items():
        if proc.poll() is None:  # still waiting for a router that refuses it
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        lines = [json.loads(line) for line in proc.stdout.read().splitlines()
                 if line.startswith("{")]
        results[name] = tag, {k: v for line in lines for k, v in line.items()}
    return results


def delivered(cell, tag: int) -> set[str]:
    with cell.seen.lock:
        return {kind for kind, tags in cell.seen.tags.items() if tag in tags}


def test_the_robot_side_runs_normally_over_tls(cell):
    """The hosted controller in simbot, the gripper module and the recorder (and the
    laptop's bridge) are up and talking through the TLS router."""
    t = cell.topics

    def up() -> bool:
        assert cell.robot.poll() is None, cell.robot.stdout.read()
        with cell.seen.lock:
            health = dict(cell.seen.health)
        return all(cell.seen.count(k) > 20 for k in (t.joint_state, t.control_status,
                                                     t.alpha, t.gripper_module_state)) \
            and all(s in health for s in ("simbot", "controller", "recorder",
                                          "headset_bridge")) \
            and health.get("gripper", {}).get("received.joint_state", 0) > 0 \
            and health["recorder"].get("recorded.joint_state", 0) > 0

    # The gripper module reads joint states over TLS, the recorder records them.
    assert wait_until(up, 40, poll_s=0.1), (cell.seen.counts, cell.seen.health)
    # wait_for_services' liveliness queries see every service, the laptop's bridge too.
    alive = {str(r.ok.key_expr).rsplit("/", 1)[-1]
             for r in cell.session.liveliness().get(t.alive("*"), timeout=2.0) if r.ok}
    assert {"simbot", "controller", "gripper", "recorder", "headset_bridge"} <= alive


def test_the_robot_credentials_may_command_the_robot(cell, probes):
    """The positive control of the laptop's test: the same messages, published with the
    robot's credentials, all arrive."""
    tag, out = probes["robot"]
    assert out.get("open") and out.get("joint_states", 0) > 100, out
    assert delivered(cell, tag) == set(KINDS)


def test_the_laptop_publishes_hands_and_reads_the_cell_but_cannot_command_the_arm(
        cell, probes):
    tag, out = probes["laptop"]
    assert out.get("open"), out
    assert out.get("joint_states", 0) > 100, "the laptop reads the joint states"
    # Its torque, gripper and robot requests end at the router; its hand targets pass.
    assert delivered(cell, tag) == {"hand_target"}
    # The robot PC's recorder records what the laptop sends.
    assert wait_until(lambda: cell.seen.health.get("recorder", {})
                      .get("recorded.hand_target", 0) > 0, 10)


@pytest.mark.parametrize("name", ["no_ca", "wrong_password", "stranger",
                                  "no_client_certificate", "plain_tcp"])
def test_a_client_the_cell_does_not_know_gets_nothing_in_or_out(cell, probes, name):
    tag, out = probes[name]
    assert not out.get("open"), f"{name}: the router let it in: {out}"
    assert out.get("joint_states", 0) == 0
    assert delivered(cell, tag) == set()
