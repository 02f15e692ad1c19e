"""Zenoh configuration: where a service's session listens and connects, and the prefix.

Defaults: peer mode on loopback, multicast scouting off. The run scripts and tools make
the robot side the cell's router and every other service a client of it. Mode, endpoints
and the topic prefix come from a TOML file's [bus] table; command-line flags override.
A full Zenoh JSON5 config (TLS, authentication, access control: the secure cell that
`handover certs` makes) comes with --zenoh-config; its mode and endpoints then replace the
bus file's (see load_bus_config).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import tomllib
import zenoh

from shared.params import ConfigError, build
from shared.ports import endpoint_in_use
from shared.topics import DEFAULT_PREFIX, Topics

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
WAIT_BEFORE_DROP_US = 1000
TX_QUEUE_BATCHES = 16  # per priority and link (zenoh's default: 2)


@dataclass(frozen=True)
class BusConfig:
    """Where a service's Zenoh session listens and connects, and the topic prefix.

    mode: "peer" (default), "client" or "router". The deployments here make the robot
    side (simbot or a driver) the cell's router and every other service its client: all
    traffic then has one well-defined path, and the 1 kHz loop between robot and
    controller is a single direct link. listen / connect: Zenoh endpoints
    (e.g. "tcp/127.0.0.1:7447"). zenoh_config: optional path to a full Zenoh JSON5 config
    applied first, for anything this table does not cover (a relative path in a bus
    file is relative to that file; relative file names inside the Zenoh config are
    relative to the Zenoh config). low_latency: Zenoh's low-latency transport (no
    batching, no priorities, no queues); it shortens the 1 kHz round trip, but it cannot
    drop: one subscriber too slow to read (a viewer on Wi-Fi) fills its link and blocks
    every put of its publishers, the robot's 1 kHz loop included. Off by default; a bus
    file may turn it on for a cell whose subscribers all keep up. Every peer of a cell
    must use the same setting.
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    prefix: str = DEFAULT_PREFIX
    zenoh_config: str = ""
    low_latency: bool = False

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ConfigError(f"mode = {self.mode!r}: must be peer, client or router")
        for endpoint in self.listen + self.connect:
            if "/" not in endpoint:
                raise ConfigError(f"endpoint {endpoint!r}: expected <proto>/<address>")
        Topics(self.prefix)  # validates the prefix

    @property
    def topics(self) -> Topics:
        return Topics(self.prefix)


def load_bus_config(path: str | Path | None = None, **overrides: Any) -> BusConfig:
    """BusConfig from a TOML file's [bus] table (or defaults), then keyword overrides.

    Overrides that are None are ignored, so argparse values can be passed straight in.
    Mode and endpoints, most specific first: the override flags; a Zenoh config given as
    the `zenoh_config` override (--zenoh-config); the [bus] table; a Zenoh config the
    table names; the defaults. So a secure cell's config is not undone by the loopback
    endpoints of a default bus file.
    """
    data: dict[str, Any] = {}
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_text(encoding="utf-8")).get("bus", {})
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"bus config {path}: {exc}") from None
        if not isinstance(data, dict):
            raise ConfigError(f"bus config {path}: bus must be a table")
        named = data.get("zenoh_config")
        if isinstance(named, str) and named and not Path(named).is_absolute():
            data["zenoh_config"] = str(Path(path).parent / named)  # beside the bus file
    given = {k: (tuple(v) if isinstance(v, list) else v) for k, v in overrides.items()
             if v is not None}
    if given.get("zenoh_config"):
        data = {k: v for k, v in data.items() if k not in _FILE_FIELDS}
    try:  # BusConfig's own checks and the topic prefix's raise ValueError
        cfg = replace(build(BusConfig, data, "bus"), **given)
        if not cfg.zenoh_config:
            return cfg
        from_file = _file_endpoints(cfg.zenoh_config)
        return replace(cfg, **{k: v for k, v in from_file.items()
                               if k not in data and k not in given})
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(f"bus: {exc}") from None


# The BusConfig fields a full Zenoh config can carry.
_FILE_FIELDS = ("mode", "listen", "connect")
# The keys of a Zenoh config that name files: relative ones are relative to the config.
_PATH_KEYS = tuple(f"transport/link/tls/{k}" for k in (
    "root_ca_certificate", "listen_private_key", "listen_certificate",
    "connect_private_key", "connect_certificate")) + ("transport/auth/usrpwd/dictionary_file",)


def _read_zenoh_file(path: str) -> zenoh.Config:
    try:
        return zenoh.Config.from_file(path)
    except Exception as exc:  # zenoh raises its own ZError for a missing or bad file
        raise ConfigError(f"zenoh config {path}: {exc}") from None


def _file_endpoints(path: str) -> dict[str, Any]:
    """The mode and endpoint lists a Zenoh config file sets itself (not its defaults, which
    Zenoh gives per mode)."""
    zc = _read_zenoh_file(path)
    found: dict[str, Any] = {}
    mode = json.loads(zc.get_json("mode"))
    if mode is not None:
        found["mode"] = mode
    for name in ("listen", "connect"):
        endpoints = json.loads(zc.get_json(f"{name}/endpoints"))
        if isinstance(endpoints, list) and endpoints:
            found[name] = tuple(endpoints)
    return found


def _resolve_paths(zc: zenoh.Config, config_path: Path) -> None:
    """Make the config's relative file names relative to the config file, not to the
    working directory, so that a cell's folder works wherever it is copied."""
    for key in _PATH_KEYS:
        value = json.loads(zc.get_json(key))
        if isinstance(value, str) and value and not Path(value).is_absolute():
            zc.insert_json5(key, json.dumps(str(config_path.parent / value)))


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    if cfg.zenoh_config:
        zc = _read_zenoh_file(cfg.zenoh_config)
        _resolve_paths(zc, Path(cfg.zenoh_config).resolve())
    else:
        zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps(cfg.mode))
    zc.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    if cfg.listen:
        zc.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    elif cfg.mode == "peer":
        # Listen on an ephemeral loopback port so that peers can mesh directly.
        zc.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    if cfg.connect:
        zc.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
        if cfg.mode == "client":
            # A client without its router is useless: wait for it instead of failing.
            zc.insert_json5("connect/timeout_ms", "-1")
            zc.insert_json5("connect/exit_on_failure", "false")
        # Services start in any order: retry soon and keep retrying a missing peer.
        zc.insert_json5("connect/retry", json.dumps(
            {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}))
    if cfg.low_latency:
        zc.insert_json5("transport/unicast/lowlatency", "true")
        zc.insert_json5("transport/unicast/qos/enabled", "false")
    # A full link (a subscriber too slow to read) waits at most 1 ms, then drops: no
    # sender waits on it for longer, and a healthy subscriber that falls briefly behind
    # under load still gets every 1 kHz sample (docs/performance.md, Zenoh's transport).
    zc.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop",
                    json.dumps(WAIT_BEFORE_DROP_US))
    # Deeper queues: a subscriber that pauses (a recorder writing a chunk) loses nothing;
    # only one that stays behind does.
    for priority in ("real_time", "interactive_high", "interactive_low", "data_high", "data",
                     "data_low", "background"):
        zc.insert_json5(f"transport/link/tx/queue/size/{priority}", json.dumps(TX_QUEUE_BATCHES))
    return zc


def open_session(cfg: BusConfig) -> zenoh.Session:
    """Open a Zenoh session; use it as a context manager so it closes on exit. A listen
    port another process holds raises shared.ports.PortInUse, naming the holder."""
    try:
        return zenoh.open(zenoh_config(cfg))
    except zenoh.ZError as exc:
        taken = endpoint_in_use(str(exc), cfg.listen, f"the Zenoh {cfg.mode}'s listen port")
        if taken is None:
            raise
        raise taken from None


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The command-line flags every service shares: bus file, prefix, endpoints, logging."""
    parser.add_argument("--bus", help="TOML file with a [bus] table (mode, endpoints, prefix)")
    parser.add_argument("--prefix", help="topic prefix (overrides the bus file)")
    parser.add_argument("--mode", choices=("peer", "client", "router"),
                        help="Zenoh mode (overrides the bus file)")
    parser.add_argument("--listen", action="append", help="Zenoh endpoint to listen on")
    parser.add_argument("--connect", action="append", help="Zenoh endpoint to connect to")
    parser.add_argument("--zenoh-config", metavar="JSON5",
                        help="a full Zenoh config (e.g. a secure cell's, `handover certs`), "
                             "applied first; its mode and endpoints replace the bus file's")
    parser.add_argument("--log-level", default="INFO")
    parser.add_argument("--wait", choices=("auto", "spin", "sleep", "hybrid"),
                        default="auto",
                        help="how the loop waits for messages: auto spins in lockstep and "
                             "is hybrid (spins only when a message is due) in realtime")


def bus_from_args(args: argparse.Namespace) -> BusConfig:
    """The bus the command line asks for; a bad one ends the program with the reason."""
    try:
        return load_bus_config(args.bus, prefix=args.prefix, mode=args.mode,
                               listen=args.listen, connect=args.connect,
                               zenoh_config=getattr(args, "zenoh_config", None))
    except (ConfigError, ValueError) as exc:
        raise SystemExit(f"bus: {exc}") from None
