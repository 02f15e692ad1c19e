"""A service process: logging, signals, realtime priority, the garbage collector, and
`run_service`, the tail of every service's main (shared.node builds on it)."""

from __future__ import annotations

import gc
import json
import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from shared.bus.config import BusConfig, open_session
from shared.ports import PortInUse
from shared.topics import Topics

log = logging.getLogger(__name__)

def setup_logging(service: str, level: str = "INFO") -> logging.Logger:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format=f"%(asctime)s {service} %(levelname)s %(message)s")
    return logging.getLogger(service)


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
    frees its temporaries by reference counting, which needs no collector; left on, the
    collector's scans are a large share of the controller's CPU time (docs/performance.md).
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
        announce = getattr(service, "announce", None)
        if callable(announce):
            announce()  # built and subscribed: now its peers may count on it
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
