"""The node runtime: what every service of the cell is built on.

A node declares its inputs (`self.inbox(topic)`) and outputs (`self.publisher(topic)`,
`self.outlet(topic)`) by the names of shared.topics.TOPICS, and handles what arrives in
`poll_once`; the runtime owns the rest: the log, the counters, the events, the health
report and liveliness token, closing every subscription, and one `main` for all
(`node_main`: the bus flags, logging, the session, signals, the stats file). A node ticked
by joint states joins its inputs with shared.sync.StateJoin.

As a ROS 2 component or a dora-rs node, a node does no blocking work in its constructor
and does not own its thread: `run(stop)` is its whole loop.
"""

from __future__ import annotations

import argparse
import logging
import threading
from typing import ClassVar

from shared import clock
from shared.bus import (
    Counters,
    Events,
    Health,
    Idle,
    Inbox,
    Outlet,
    add_bus_arguments,
    bus_from_args,
    publisher,
    run_service,
    setup_logging,
)
from shared.topics import Topics


class Node:
    """One service: subclasses set NAME, declare their topics in __init__ and implement
    `poll_once` (True when it did some work); `stamp` is the time its health reports: the
    cell's time of the newest input a node follows (the simulation's in lockstep), this
    process's clock until it has one."""

    NAME: ClassVar[str] = ""

    def __init__(self, session, topics: Topics, logger: logging.Logger | None = None,
                 name: str = "", idle: Idle | None = None) -> None:
        self.name = name or self.NAME
        self.session, self.topics = session, topics
        self.log = logger or logging.getLogger(self.name)
        self.counters = Counters()
        self.events = Events(session, topics, self.name, self.log)
        self.health = Health(session, topics, self.name, self.counters)
        self.idle = idle or Idle("sleep")
        self.stamp: float | None = None
        self._inboxes: list[Inbox] = []

    # --- declaring inputs and outputs ---------------------------------------------------

    def inbox(self, name: str, capacity: int = 4096) -> Inbox:
        """A polled subscription to topic `name`, counted under this node's counters."""
        box = Inbox(self.session, self.topics, name, self.counters, self.log, capacity)
        self._inboxes.append(box)
        return box

    def publisher(self, name: str):
        return publisher(self.session, self.topics, name)

    def outlet(self, name: str) -> Outlet:
        """A publisher that knows whether anyone listens (skip building unread messages)."""
        return Outlet(self.session, self.topics, name)

    # --- the loop -----------------------------------------------------------------------

    def poll_once(self) -> bool:
        raise NotImplementedError

    def hot(self) -> bool:
        """Is a message due (spin rather than sleep while waiting)?"""
        return False

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            if not self.poll_once():
                self.idle(hot=self.hot())
            self.health.maybe_publish(self.health_stamp())
        self.health.publish(self.health_stamp())

    def health_stamp(self) -> float:
        return clock.now() if self.stamp is None else self.stamp

    def announce(self) -> None:
        """Declare the node alive: the runtime calls it once the node is built (a node's
        health token never appears before its subscriptions exist)."""
        self.health.announce()

    def stats(self) -> dict:
        return {"counters": self.counters.snapshot()}

    def close(self) -> None:
        for box in self._inboxes:
            box.close()
        self.health.close()

    # --- the command line (one main for every node) ---------------------------------------

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        """The node's own flags, beside the bus flags every node takes."""

    @classmethod
    def resolve_args(cls, args: argparse.Namespace) -> None:
        """Turn flags into parameters (a profile, a robot model) on `args`, ending the
        program with the reason for a bad one, before any session opens."""

    @classmethod
    def from_args(cls, session, topics: Topics, args: argparse.Namespace,
                  log: logging.Logger) -> Node:
        raise NotImplementedError

    @classmethod
    def banner(cls, args: argparse.Namespace) -> str:
        """What the start-up line says of this run."""
        return ""


def build_parser(cls: type[Node], description: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=f"handover {cls.NAME}", description=description,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_bus_arguments(parser)
    cls.add_arguments(parser)
    if not any(a.dest == "stats_json" for a in parser._actions):
        parser.add_argument("--stats-json", help="write the node's statistics here on exit")
    return parser


def node_main(cls: type[Node], argv: list[str] | None = None,
              description: str | None = None) -> int:
    """Parse the command line, open the session, run the node until SIGINT or SIGTERM."""
    return run_node(cls, build_parser(cls, description).parse_args(argv))


def run_node(cls: type[Node], args: argparse.Namespace) -> int:
    """node_main from parsed arguments."""
    log = setup_logging(cls.NAME, args.log_level)
    cls.resolve_args(args)
    bus = bus_from_args(args)
    return run_service(cls.NAME, bus, lambda session: cls.from_args(session, bus.topics, args, log),
                       log, args.stats_json, cls.banner(args))
