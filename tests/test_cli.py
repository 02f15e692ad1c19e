"""The `handover` command: help for every subcommand, and a clear error for a typo."""

from __future__ import annotations

import subprocess
import sys

import pytest

from handover import cli
from handover.cli import COMMANDS
from handover.procs import REPO_ROOT
from tests.cell import HANG_GUARD_S


def handover(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "handover", *args], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=HANG_GUARD_S)


def test_top_level_help_lists_every_command():
    out = handover("--help")
    assert out.returncode == 0
    for command in COMMANDS:
        assert command in out.stdout


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_help(command, capsys):
    # In this process: the `handover` entry point itself is run as a process above.
    with pytest.raises(SystemExit) as done:
        cli.main([command, "--help"])
    assert done.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_an_unknown_command_is_refused_by_name():
    out = handover("reech")
    assert out.returncode == 2
    assert "unknown command 'reech'" in out.stderr


@pytest.mark.parametrize("args, named", [
    (("episode", "--object", "cup"), "unknown object 'cup'"),
    (("episode", "--set", "controller.spring_main.kk=3"), "kk: unknown key"),
    (("tune-reach", "--set", "x=1"), "x: unknown key"),
    (("tune", "--space", "nope"), "search space 'nope' not found"),
])
def test_a_bad_object_or_setting_is_refused_by_name_without_a_traceback(args, named):
    out = handover(*args)
    assert out.returncode == 2
    assert named in out.stderr
    assert "Traceback" not in out.stderr


def test_one_flag_puts_the_franka_driver_in_simbots_place():
    from handover.run import parse_args, services_for

    def plan(*argv):
        args = parse_args(["robot", "--logs", "out/x", *argv])
        return {name: (module, service_args) for name, module, service_args
                in services_for(args)}

    sim = plan()
    assert "simbot" in sim and "franka" not in sim
    assert sim["simbot"][1][sim["simbot"][1].index("--robot") + 1] == "panda"
    real = plan("--fci-host", "172.16.0.2")
    assert "simbot" not in real and real["franka"][0] == "handover.driver"
    driver = real["franka"][1]
    assert driver[driver.index("--fci-host") + 1] == "172.16.0.2"
    # Every service that knows the arm's model is told the same one.
    for name in ("franka", "recorder"):
        argv = real[name][1]
        assert argv[argv.index("--robot") + 1] == "fr3", name
    standalone = plan("--fci-host", "172.16.0.2", "--controller", "standalone",
                      "--robot", "panda")
    assert standalone["controller"][1][standalone["controller"][1].index("--robot") + 1] \
        == "panda"
    with pytest.raises(SystemExit):
        parse_args(["sim", "--fci-host", "172.16.0.2"])


def test_a_driver_with_no_robot_at_its_address_says_so_without_a_traceback():
    pytest.importorskip("franky")
    from handover.procs import free_port

    out = handover("franka", "--fci-host", "127.0.9.9", "--mode", "router", "--listen",
                   f"tcp/127.0.0.1:{free_port()}", "--prefix", "handover/test/nobody")
    assert out.returncode != 0
    assert "cannot connect to the arm at 127.0.9.9" in out.stderr
    assert "Traceback" not in out.stderr


def test_the_laptop_bridge_serves_the_page_or_hts_when_asked():
    from handover.run import parse_args, services_for

    def bridge(*argv):
        args = parse_args(["laptop", "--logs", "out/x", *argv])
        return {name: a for name, _, a in services_for(args)}["bridge"]

    assert "--web" not in bridge() and "--client" not in bridge()
    web = bridge("--web", "0.0.0.0:8443", "--calibration", "cal.json", "--robot", "fr3")
    assert web[web.index("--web") + 1] == "0.0.0.0:8443"
    assert web[web.index("--calibration") + 1] == "cal.json"
    assert web[web.index("--robot") + 1] == "fr3"  # calibrations are stored per robot
    hts = bridge("--hts")
    assert hts[hts.index("--client") + 1] == "hts"


@pytest.mark.parametrize("args, named", [
    (("--client", "web", "--timing", "lockstep"), "wall clock"),
    (("--web", "127.0.0.1:notaport"), "expected HOST:PORT"),
    (("--client", "hts", "--hts-udp", "off", "--hts-tcp", "off"), "nothing to listen on"),
    (("--web", "10.0.0.1:8443", "--cert", "missing.pem", "--key", "missing.key"),
     "no such certificate file"),
    (("--web", "10.0.0.1:8443", "--cert", "only.pem"), "--cert and --key go together"),
])
def test_bad_headset_client_options_are_refused_by_name(args, named):
    out = handover("bridge", *args)
    assert out.returncode != 0
    assert named in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
