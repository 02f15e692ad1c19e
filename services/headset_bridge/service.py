"""The headset bridge service: the headset protocol endpoint (UDP) and the hand target.

Hand frames arrive as UDP datagrams (docs/headset-protocol.md). Each is validated; a bad
one is dropped, counted as `rejected.headset` with its reason in the health report and
the log, and the stream goes on. Good frames go through the bridge core (calibration,
filters, catalog target, tracking state) and out as a HandTarget on Zenoh, with the
calibrated 26-joint skeleton as a HandSkeleton. The
controller's grasp preview goes back to the headset that sent the last good frame, in the
headset's own frame. The held object is named on the command line and can be changed at
run time by an ObjectSelection message. With --capture FILE it also writes every datagram
as it arrived to a capture file (shared/capture.py), which `handover replay` plays back
(from the page or HTS: the holding hand's frames, converted to our protocol).

In realtime the targets carry the bridge's clock (shared.clock.now: the wall clock at
start, then monotonic, so a clock step changes nothing; receivers map it into theirs).
In lockstep (simulation) the bridge follows the simulator's clock: at each joint state it
takes in every datagram already sent (simbot sends a tick's frames before it publishes
the tick's state, and loopback UDP delivers at once), then answers with a target stamped
with that state's time, so that the controller and the gripper module, synchronised on
it, see the same target at the same tick in every run.

Beside our UDP protocol it speaks to headsets that exist today (realtime only): the WebXR
page it serves itself (`--web HOST:PORT`), and Hand Tracking Streamer (`--client hts`).
Pairing (shared/pairing.py, docs/headset-protocol.md): over UDP the bridge takes only
frames sealed with the key of a paired headset (paired once with the one-time code it
logs); the page only over a WebSocket opened with the token of the link it prints. Of the
paired, one headset at a time is heard: the first, until it leaves; a silent one is
tracking lost, never a reason to listen to another. Anything else is dropped, counted by
reason and logged at most once a second; every peer is rate-limited.
Those clients have no spatial anchor: their anchor comes from a calibration (pinches at
known points, calibration.py), stored per robot and client in `--calibration FILE`.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import replace
from pathlib import Path

from services.headset_bridge.bridge import SERVICE, BridgeService
from services.headset_bridge.headsets import ClientOptions, default_calibration_file
from services.headset_bridge.udp import default_pairing_file
from services.headset_bridge.web import WebConfig, ensure_certificate
from shared.bus import add_bus_arguments, bus_from_args, run_service, setup_logging
from shared.catalog import lookup
from shared.pairing import PairingStore
from shared.params import ConfigError
from shared.ports import is_loopback
from shared.robot import add_robot_argument, robot_model


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover bridge", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(p)
    p.add_argument("--object", default="cardboard_box", help="catalog name of the object")
    p.add_argument("--udp", default="127.0.0.1:5005",
                   help="host:port for headset frames of our own protocol (always on)")
    p.add_argument("--timing", choices=("lockstep", "realtime"), default="realtime")
    p.add_argument("--stats-json", help="write the counters here on exit")
    p.add_argument("--capture", metavar="FILE",
                   help="write the raw headset stream here (replay: handover replay FILE)")
    p.add_argument("--client", choices=("udp", "web", "hts"), default="udp",
                   help="the headset client besides our UDP protocol: web (the WebXR page "
                        "served on --web) or hts (Hand Tracking Streamer on --hts-udp and "
                        "--hts-tcp); realtime only (see docs/headset.md)")
    p.add_argument("--web", metavar="HOST:PORT",
                   help="serve the headset page here (with --client web the default is "
                        f"{DEFAULT_WEB}: USB with adb reverse; may go with --client hts)")
    p.add_argument("--tls", choices=("auto", "on", "off"), default="auto",
                   help="the page over HTTPS (auto: unless HOST is a loopback address)")
    p.add_argument("--cert", metavar="PEM", help="the page's certificate (chain), e.g. "
                   "issued by the lab CA; with --key. Default: a self-signed one made once")
    p.add_argument("--key", metavar="PEM", help="the private key of --cert")
    p.add_argument("--hts-udp", default="0.0.0.0:9000", metavar="HOST:PORT",
                   help="HTS datagrams (Wi-Fi; the app's default port); 'off' to not listen")
    p.add_argument("--hts-tcp", default="127.0.0.1:8000", metavar="HOST:PORT",
                   help="HTS over TCP (USB: adb reverse tcp:8000 tcp:8000); 'off' to not "
                        "listen")
    p.add_argument("--hand", choices=("right", "left"), default="right",
                   help="the hand that holds the object (both are drawn)")
    add_robot_argument(p)
    p.add_argument("--calibration", metavar="FILE",
                   help="the calibration store (default: "
                        "$XDG_CONFIG_HOME/vmc-handover/calibration.json)")
    p.add_argument("--pairing", metavar="FILE",
                   help="the pairing store: paired headsets' keys and the page's token "
                        "(default: $XDG_CONFIG_HOME/vmc-handover/pairing.json)")
    p.add_argument("--pair", action="store_true",
                   help="show a one-time pairing code for a headset of our UDP protocol "
                        "(shown anyway while none is paired)")
    p.add_argument("--hts-from", metavar="ADDRESS",
                   help="take HTS datagrams from this address only (HTS cannot sign them)")
    p.add_argument("--calibrate", choices=("touch",),
                   help="start a calibration at once (for HTS, which has no screen: the "
                        "steps are logged)")
    return p


DEFAULT_WEB = "127.0.0.1:8080"


def _address(text: str, what: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise ConfigError(f"{what} {text!r}: expected HOST:PORT") from None
    if not 0 <= number <= 65535:
        raise ConfigError(f"{what} {text!r}: port out of range")
    return host or "127.0.0.1", number


def client_options(args: argparse.Namespace, log: logging.Logger) -> ClientOptions:
    """The clients' options from the command line; ConfigError names a bad one. `--web`
    serves the page beside `--client hts`, so one bridge can take either app."""
    web = bool(args.web) or args.client == "web"
    if (web or args.client == "hts") and args.timing == "lockstep":
        raise ConfigError(f"--client {'web' if web else 'hts'}: a real headset runs on the "
                          "wall clock (--timing realtime)")
    robot_model(args.robot)
    options = ClientOptions(hand=args.hand, robot=args.robot, calibrate=args.calibrate,
                            calibration_file=Path(args.calibration) if args.calibration
                            else None, pair=args.pair, hts_from=args.hts_from,
                            pairing_file=Path(args.pairing) if args.pairing else None)
    if web:
        options = replace(options, web=_web_config(args, log))
    if args.client == "hts":
        udp = None if args.hts_udp == "off" else _address(args.hts_udp, "--hts-udp")
        tcp = None if args.hts_tcp == "off" else _address(args.hts_tcp, "--hts-tcp")
        if udp is None and tcp is None:
            raise ConfigError("--client hts with --hts-udp off and --hts-tcp off: "
                              "nothing to listen on")
        options = replace(options, hts_udp=udp, hts_tcp=tcp)
    return options


def _web_config(args: argparse.Namespace, log: logging.Logger) -> WebConfig:
    host, port = _address(args.web or DEFAULT_WEB, "--web")
    tls = args.tls == "on" or (args.tls == "auto" and not is_loopback(host))
    if bool(args.cert) != bool(args.key):
        raise ConfigError("--cert and --key go together")
    if not tls:
        return WebConfig(host, port)
    if args.cert:
        for name in (args.cert, args.key):
            if not Path(name).is_file():
                raise ConfigError(f"no such certificate file: {name}")
        return WebConfig(host, port, Path(args.cert), Path(args.key))
    cert, key = ensure_certificate(default_tls_dir(), host, log)
    return WebConfig(host, port, cert, key)


def default_tls_dir() -> Path:
    return default_calibration_file().parent / "tls"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = setup_logging(SERVICE, args.log_level)
    try:
        lookup(args.object)
        udp = _address(args.udp, "--udp")
        options = client_options(args, log)
        PairingStore(options.pairing_file or default_pairing_file())  # readable?
    except (ConfigError, ValueError) as exc:  # PairingError is a ValueError
        raise SystemExit(f"{SERVICE}: {exc}") from None
    bus = bus_from_args(args)
    return run_service(
        SERVICE, bus,
        lambda session: BridgeService(session, bus.topics, args.object, udp, args.timing, log,
                                      args.capture, options),
        log, args.stats_json, f"udp {udp[0]}:{udp[1]}, object {args.object}")


if __name__ == "__main__":
    raise SystemExit(main())
