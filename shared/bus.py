"""Zenoh session helper and the validated-subscription plumbing every service uses.

Defaults: peer mode on loopback, multicast scouting off. The run scripts and tools make
the robot side the cell's router and every other service a client of it. Mode, endpoints
and the topic prefix come from a TOML file's [bus] table; command-line flags override.
A full Zenoh JSON5 config (TLS, authentication, access control: the secure cell that
`handover certs` makes) comes with --zenoh-config; its mode and endpoints then replace the
bus file's (see load_bus_config).
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import tomllib
import zenoh

from shared.messages import Event, Message, MessageError, ServiceHealth
from shared.params import ConfigError, build
from shared.ports import PortInUse, endpoint_in_use
from shared.topics import DEFAULT_PREFIX, Topics

log = logging.getLogger(__name__)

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
    batching, no priorities, no queues); it cuts the 1 kHz round trip by about 40%, but
    it cannot drop: one subscriber too slow to read (a viewer on Wi-Fi) fills its link
    and blocks every put of its publishers, the robot's 1 kHz loop included (measured:
    the cell froze within a minute). Off by default; a bus file may turn it on for a
    cell whose subscribers all keep up. Every peer of a cell must use the same setting.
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
    # sender waits on it for longer (measured: a subscriber taking 0.2 s a message
    # leaves a realtime cell handing over). Shallower waits dropped 1 kHz samples to a
    # healthy recorder under load.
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


def control_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher for the 1 kHz control loop (joint states, torques): no batching, top
    priority."""
    return session.declare_publisher(key, express=True, priority=zenoh.Priority.REAL_TIME)


class Outlet:
    """A publisher that knows whether anyone subscribes, so that a 1 kHz loop can skip
    building messages nobody will read (Zenoh matching status, kept by a listener)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.publisher = session.declare_publisher(key)
        self.wanted = bool(self.publisher.matching_status.matching)
        self._listener = self.publisher.declare_matching_listener(self._on_matching)

    def _on_matching(self, status: zenoh.MatchingStatus) -> None:
        self.wanted = bool(status.matching)

    def put(self, payload: bytes) -> None:
        self.publisher.put(payload)


class Counters:
    """Thread-safe named counters (messages received, rejected by reason, ...)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self.last_error = ""

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + n

    def error(self, name: str, text: str) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + 1
            self.last_error = text[:500]

    def get(self, name: str) -> int:
        with self._lock:
            return self._counts.get(name, 0)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)


class _RateLimitedLog:
    """Logs the first few occurrences of a problem, then one line per `every` seconds."""

    def __init__(self, every: float = 2.0, burst: int = 5) -> None:
        self.every, self.burst = every, burst
        self._seen: dict[str, tuple[int, float]] = {}
        self._lock = threading.Lock()

    def warn(self, logger: logging.Logger, key: str, text: str) -> None:
        now = time.monotonic()
        with self._lock:
            n, last = self._seen.get(key, (0, 0.0))
            n += 1
            show = n <= self.burst or now - last >= self.every
            self._seen[key] = (n, now if show else last)
        if show:
            logger.warning("%s (occurrence %d)", text, n)


_limited = _RateLimitedLog()


def _decoder(key: str, msg_type: type[Message], counters: Counters,
             logger: logging.Logger) -> Callable[[zenoh.Sample], Any]:
    name = msg_type.__name__

    def decode(sample: zenoh.Sample) -> Any:
        try:
            msg = msg_type.decode(sample.payload.to_bytes())
        except MessageError as exc:
            counters.error(f"rejected.{name}", f"{key}: {exc}")
            _limited.warn(logger, f"reject:{key}", f"rejected message on {key}: {exc}")
            return None
        counters.add(f"received.{name}")
        return msg

    return decode


class Inbox:
    """A subscription that a service's own loop polls (no callback, no thread hand-off).

    Samples queue in order (up to `capacity`); every one is decoded when polled, so an
    invalid payload is always dropped, counted as `rejected.<message type>` and logged
    with its reason, even when a realtime loop only wants the newest valid message.
    """

    def __init__(self, session: zenoh.Session, key: str, msg_type: type[Message],
                 counters: Counters, logger: logging.Logger = log,
                 capacity: int = 4096) -> None:
        self._sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))
        self._decode = _decoder(key, msg_type, counters, logger)

    def poll(self) -> Any:
        """The next valid message, or None when nothing is waiting."""
        while True:
            sample = self._sub.try_recv()
            if sample is None:
                return None
            msg = self._decode(sample)
            if msg is not None:
                return msg

    def drain(self) -> list:
        """Every valid message waiting, oldest first."""
        out = []
        while (msg := self.poll()) is not None:
            out.append(msg)
        return out

    def close(self) -> None:
        self._sub.undeclare()


class Idle:
    """How a polling loop waits for its next message.

    A thread that sleeps pays tens of microseconds to wake up, and then runs with cold
    caches (measured on a 2-core VM: a controller tick takes ~3x longer after a sleep).
    Spinning avoids both but costs a core, and a virtual machine whose host caps CPU time
    may then freeze the whole process for ~100 ms, which a realtime loop cannot afford.

    spin: always yield-and-look (lockstep: about three times faster).
    sleep: always give the CPU back for `sleep_s` between looks.
    hybrid: sleep, except in the windows the loop marks hot (when a message is due),
        where it spins. The realtime default: warm when it matters, idle otherwise.
    """

    MODES = ("auto", "spin", "sleep", "hybrid")

    @staticmethod
    def for_timing(timing: str, wait: str = "auto") -> Idle:
        """`auto` spins in lockstep and is hybrid in realtime."""
        if wait not in Idle.MODES:
            raise ValueError(f"wait = {wait!r}: choose one of {Idle.MODES}")
        if wait == "auto":
            wait = "spin" if timing == "lockstep" else "hybrid"
        return Idle(wait)

    def __init__(self, mode: str, sleep_s: float = 0.0001) -> None:
        self.mode, self.sleep_s = mode, sleep_s

    def __call__(self, hot: bool = False) -> None:
        if self.mode == "spin" or (hot and self.mode == "hybrid"):
            os.sched_yield()
        else:
            time.sleep(self.sleep_s)


class Events:
    """A service's events: logged, and published on its events key (shared.messages.Event).
    For what happens once (a hold, a refusal, a transition), not for every tick."""

    def __init__(self, session: zenoh.Session, topics: Topics, service: str,
                 logger: logging.Logger) -> None:
        self.service, self.log = service, logger
        self._pub = session.declare_publisher(topics.events(service))

    def emit(self, stamp: float, code: str, severity: str, detail: str) -> None:
        self.log.log(logging.INFO if severity == "info" else logging.WARNING, "%s: %s",
                     code, detail)
        self._pub.put(Event(stamp=max(stamp, 0.0), source=self.service, code=code,
                            severity=severity, detail=detail[:512]).encode())


class Periodic:
    """Publishes the message `make()` returns on `key` about every `period_s` (a robot's
    RobotInfo): for what a late joiner must learn without asking."""

    def __init__(self, session: zenoh.Session, key: str, period_s: float = 1.0) -> None:
        self._pub = session.declare_publisher(key)
        self.period_s = period_s
        self._last = -math.inf

    def maybe_publish(self, make: Callable[[], Message]) -> None:
        now = time.monotonic()
        if now - self._last >= self.period_s:
            self._last = now
            self._pub.put(make().encode())


class Health:
    """Publishes a service's counters on its health key about once a second."""

    def __init__(self, session: zenoh.Session, topics: Topics, service: str,
                 counters: Counters, period_s: float = 1.0) -> None:
        self.service, self.counters, self.period_s = service, counters, period_s
        self._pub = session.declare_publisher(topics.health(service))
        self._token = session.liveliness().declare_token(topics.alive(service))
        self._last = 0.0

    def maybe_publish(self, stamp: float, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < self.period_s:
            return
        self._last = now
        self.publish(stamp)

    def publish(self, stamp: float) -> None:
        # Every counter that fits in a health message (thousands), the rest counted.
        msg = ServiceHealth(stamp=max(stamp, 0.0), service=self.service,
                            counters=ServiceHealth.SCHEMA["counters"].fitting(
                                self.counters.snapshot()),
                            last_error=self.counters.last_error)
        self._pub.put(msg.encode())

    def close(self) -> None:
        self._token.undeclare()


def setup_logging(service: str, level: str = "INFO") -> logging.Logger:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format=f"%(asctime)s {service} %(levelname)s %(message)s")
    return logging.getLogger(service)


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


def enter_realtime(priority: int, logger: logging.Logger) -> bool:
    """Run the calling thread under SCHED_FIFO at `priority` (1-99), as a robot PC runs its
    control loop (Zenoh's threads keep their normal priority). 0: stay as it is. Refused
    (no root, no CAP_SYS_NICE, no such policy): say so and go on at normal priority."""
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        logger.warning("realtime priority %d refused (%s): the loop runs at normal "
                       "priority", priority, exc)
        return False
    logger.info("realtime loop at SCHED_FIFO priority %d", priority)
    return True


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, so a service's loop can end cleanly."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    return stop


def wait_for_services(session: zenoh.Session, topics: Topics, names: tuple[str, ...],
                      stop: threading.Event, logger: logging.Logger = log) -> bool:
    """Block until every named service's liveliness token is present (or `stop`)."""
    missing = set(names)
    announced = 0.0
    while missing and not stop.is_set():
        for name in sorted(missing):
            replies = list(session.liveliness().get(topics.alive(name), timeout=0.2))
            if any(r.ok is not None for r in replies):
                missing.discard(name)
        if missing and time.monotonic() - announced > 5.0:
            logger.info("waiting for %s", ", ".join(sorted(missing)))
            announced = time.monotonic()
        if missing:
            stop.wait(0.05)
    return not missing


def quiet_garbage_collector() -> None:
    """Keep Python's cycle collector off the 1 kHz path.

    Everything loaded at start-up (MuJoCo, pinocchio, numpy) is moved to a permanent
    generation that is never scanned again, and young collections become rare: each tick
    frees its temporaries by reference counting, which needs no collector. Measured here,
    the collector otherwise took about a quarter of the controller's CPU time.
    """
    gc.collect()
    gc.freeze()
    gc.set_threshold(100_000, 50, 1000)


def run_service(name: str, bus: BusConfig, build: Callable[[zenoh.Session], Any],
                logger: logging.Logger, stats_json: str | None = None,
                banner: str = "") -> int:
    """Open the session, build the service, run its loop until SIGINT or SIGTERM, then
    close it (and write its `stats()` to `stats_json`). The tail of every service main."""
    # A client waits inside Zenoh (Rust) for its router, where no Python signal handler
    # runs: until the session is open, SIGINT and SIGTERM end the process at once (there
    # is nothing to clean up yet), instead of waiting for a SIGKILL.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)
    # A port in use ends the service with one line that names it and its holder.
    try:
        session = open_session(bus)
    except PortInUse as exc:
        raise SystemExit(f"{name}: {exc}") from None
    stop = stop_on_signals()
    with session:
        try:
            service = build(session)
        except PortInUse as exc:
            raise SystemExit(f"{name}: {exc}") from None
        quiet_garbage_collector()
        logger.info("%s up: %s, prefix %s", name, banner, bus.prefix)
        try:
            service.run(stop)
        finally:
            logger.info("%s stopping", name)
            service.close()
            if stats_json:
                Path(stats_json).write_text(json.dumps(service.stats(), indent=2))
            logger.info("%s closed, closing its session", name)
    logger.info("%s down", name)
    return 0
