"""The recorder service: every handover stream of a cell into Rerun recordings (.rrd).

It subscribes to the whole cell (`<prefix>/**`), decodes each message with the same strict
validation as the services, and hands it to the recorder core, which writes the 3D scene
(the Panda from its URDF, the hand skeleton, the object, gripper and target points, the
virtual springs coloured by force, the repulsive spheres, the grasp preview as a ghost
gripper), the time series and the event log, with a default viewer layout. A malformed
message is counted (`rejected.<topic>`), noted in the recording's /log/recorder and
skipped; a missing sequence number on a 1 kHz stream is counted as `missing.<topic>`. A
publisher that goes away only stops its stream.

`--out FILE.rrd` writes one file; `--out DIR` writes segments (services.recorder.segments):
a .rrd per handover and a rolling one while none ends, the robot's meshes once, and
index.csv, which `handover view DIR` lists and selects from. Everything is flushed to the
file once a second: a recorder killed outright loses at most that second. On SIGINT/SIGTERM
the recorder writes what it holds and closes its file, which then opens in `handover view`.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
import time
from pathlib import Path

import rerun as rr
import zenoh

from services.recorder.core import SessionRecorder
from services.recorder.draw import Scale
from services.recorder.layout import blueprint
from services.recorder.rows import SCENE_HZ
from services.recorder.segments import APPLICATION, Segments, Verdict
from shared import clock
from shared import messages as m
from shared.catalog import load_catalog
from shared.node import Node, node_main
from shared.params import ControllerParams, add_profile_arguments, profile_from_args
from shared.robot import PANDA, RobotModel, add_robot_argument, robot_model
from shared.topics import Topics

# Each send_columns call costs about 1 ms whatever its length: send a buffer once it holds
# a second of a 1 kHz stream, or every 2 s at the latest.
FLUSH_ROWS, FLUSH_EVERY_S = 1000, 1.0
# A rolling segment while no handover ends. Rerun's file sink holds each chunk's entry of
# the file's footer (its manifest, about 2 KB a chunk; some 50 chunks a second here) in
# memory until the file closes: a segment of 3 minutes holds under 20 MB of it.
SEGMENT_S = 180.0
POLL_S = 0.002
NICENESS = 10
NOTE_FIRST, NOTE_EVERY = 5, 100  # invalid messages noted in the recording
MAX_ROUTES = 512  # keys whose route is remembered


class RecorderService(Node):
    """Every message of the cell, routed by the topic table (shared.topics) to the core."""

    NAME = "recorder"

    def __init__(self, session, topics: Topics, out: Path, timing: str, scale: Scale,
                 logger: logging.Logger | None = None, robot: RobotModel = PANDA,
                 components: type = ControllerParams, scene_hz: float = SCENE_HZ,
                 segment_s: float = SEGMENT_S, wall_origin: float | None = None) -> None:
        super().__init__(session, topics, logger)
        self.out = out
        # A directory: a segment per handover (services.recorder.segments); a .rrd: one file.
        self.segments = None if out.suffix == ".rrd" else Segments(
            out, _stream, blueprint(), segment_s)
        if self.segments is None:
            out.parent.mkdir(parents=True, exist_ok=True)
            self.rec = _stream(f"{out.stem}-{time.time()}")
            self.rec.save(str(out), default_blueprint=blueprint())
        else:
            self.rec = self.segments.stream
        self.core = SessionRecorder(self.rec, timing, scale, load_catalog(), robot, components,
                                    scene_hz, wall_origin)
        if self.segments is not None:  # the robot's meshes and the layout once
            self.segments.write_model(self.core.log_model)
            self.segments.start(time.time())
        self.core.log_static(model=self.segments is None)
        # A deep FIFO: the zenoh thread only queues, this loop decodes (1 kHz streams
        # arrive in bursts when the host is busy; nothing may be lost).
        self.sub = session.declare_subscriber(topics.everything,
                                              zenoh.handlers.FifoChannel(1 << 18))
        self._routes: dict[str, tuple] = {}

    def run(self, stop: threading.Event) -> None:
        # A recorder only watches: the control loops come first for the CPU. Its deep
        # FIFO holds what arrives while it waits, and it catches up in the pauses.
        os.nice(NICENESS)
        next_flush = time.monotonic()
        while not stop.is_set():
            got = self.drain()
            if time.monotonic() >= next_flush or self.core.pending() >= FLUSH_ROWS:
                self.core.flush()
                self._publish_counters()
                self.rec.flush(timeout_sec=0.0)  # to the file: a kill loses at most 1 s
                next_flush = time.monotonic() + FLUSH_EVERY_S
            if self.segments is not None:
                self._maybe_next_segment()
            if not got:
                time.sleep(POLL_S)
        self.drain()

    def _maybe_next_segment(self) -> None:
        closed = self.segments.follow(self.core, time.time(), self._log_counters)
        if closed is not None:
            self._closed(closed)

    def _log_counters(self) -> None:
        self.core.log_counters(self.counters.snapshot(), clock.now())

    def _closed(self, path: Path) -> None:
        self.counters.add("segments")
        self.log.info("segment %s", path.name)

    def drain(self) -> int:
        n = 0
        received = clock.now()
        while (sample := self.sub.try_recv()) is not None:
            self.take(str(sample.key_expr), sample.payload.to_bytes(), received)
            n += 1
        return n

    def take(self, key: str, payload: bytes, received: float) -> None:
        """One raw sample: decoded, recorded, or counted and noted when it is not valid."""
        route = self._routes.get(key) or self._route(key)
        if route is None:
            return
        topic, service, recorded = route
        kind = topic.name
        try:  # a message that decodes can still not fit (diagnostics of another layout)
            msg = topic.message.decode(payload)
            self.core.record(kind, msg, received, service)
        except m.MessageError as exc:
            self.counters.error(f"rejected.{kind}", f"{key}: {exc}")
            count = self.counters.get(f"rejected.{kind}")
            if count <= NOTE_FIRST or count % NOTE_EVERY == 0:
                self.log.warning("invalid message on %s (#%d): %s", key, count, exc)
                self.core.note(f"invalid message #{count} on {key}: {exc}")
            return
        self.counters.add(recorded)

    def _route(self, key: str) -> tuple | None:
        """A key's (topic, sending service, counter name), remembered for the keys of the
        cell (a bounded number: a stranger's made-up keys are looked up each time)."""
        route = self.topics.route(key)
        if route is None:
            self.counters.add("ignored.unknown_topic")
            return None
        topic, service = route
        if not self.core.draws(topic.name):  # a topic the recording has no view of
            self.counters.add(f"ignored.{topic.name}")
            return None
        found = (topic, service, f"recorded.{topic.name}")
        if len(self._routes) < MAX_ROUTES:
            self._routes[key] = found
        return found

    def _publish_counters(self) -> None:
        self._count_up("missing", self.core.gaps)
        self._count_up("repeated", self.core.repeats)
        self.core.log_counters(self.counters.snapshot(), clock.now())
        self.health.maybe_publish(clock.now())

    def _count_up(self, prefix: str, totals) -> None:
        """Bring counters `prefix.kind` up to the core's running totals."""
        for kind, n in totals.items():
            more = n - self.counters.get(f"{prefix}.{kind}")
            if more:
                self.counters.add(f"{prefix}.{kind}", more)

    def stats(self) -> dict:
        segments = [] if self.segments is None else [p.name for p in self.segments.closed]
        return {"file": str(self.out), "counters": self.counters.snapshot(),
                "messages": dict(self.core.messages), "rows": dict(self.core.rows),
                "segments": segments}

    def close(self) -> None:
        self.sub.undeclare()
        if self.segments is not None:  # the last segment: the session stopped in it
            super().close()
            self._closed(self.segments.finish(self.core, time.time(),
                                              Verdict("stopped", self.core.object),
                                              self._log_counters))
        else:
            self.core.log_counters(self.counters.snapshot(), clock.now())
            self.core.flush(final=True)
            super().close()
            self.rec.flush()
            self.rec.disconnect()  # writes the file's footer
        self.log.info("recorded %d messages to %s (%.1f CPU s)",
                      sum(self.core.messages.values()), self.out, time.process_time())

    @classmethod
    def add_arguments(cls, p: argparse.ArgumentParser) -> None:
        add_profile_arguments(p)
        add_robot_argument(p)
        p.add_argument("--out", required=True,
                       help="a .rrd file to write, or a directory of segments (a .rrd per "
                            "handover, named by time, object and outcome, and index.csv)")
        p.add_argument("--segment-minutes", type=float, default=SEGMENT_S / 60, metavar="M",
                       help="segments: a segment in which no handover ends closes after M "
                            "minutes (0: never)")
        p.add_argument("--scene-hz", type=float, default=SCENE_HZ, metavar="HZ",
                       help="the 3D scene's rate per entity (the plots keep every message; "
                            "0: the scene at full rate too, for debugging)")
        p.add_argument("--timing", choices=("lockstep", "realtime"), default="realtime",
                       help="lockstep: stamps are simulation time; realtime: wall time")
        p.add_argument("--wall-origin", type=float, metavar="EPOCH_S",
                       help="lockstep: the wall time of simulation time 0, to put every row "
                            "on wall_time too (a replay: the capture's start, so that it lines "
                            "up with the session's recording)")
        p.add_argument("--stats-json", help="write the counters here on exit")

    @classmethod
    def resolve_args(cls, args: argparse.Namespace) -> None:
        args.out = Path(args.out)
        if args.out.suffix and args.out.suffix != ".rrd":
            raise SystemExit(f"{cls.NAME}: --out {args.out}: a Rerun recording ends in .rrd "
                             "(or name a directory, for segments)")
        if args.wall_origin is not None and args.timing != "lockstep":
            raise SystemExit(f"{cls.NAME}: --wall-origin is for --timing lockstep")
        if args.scene_hz < 0 or args.segment_minutes < 0:
            raise SystemExit(f"{cls.NAME}: --scene-hz and --segment-minutes must be >= 0")
        profile = profile_from_args(args, cls.NAME)
        args.scale, args.components = Scale.from_profile(profile), type(profile.controller)

    @classmethod
    def from_args(cls, session, topics, args, log) -> RecorderService:
        return cls(session, topics, args.out, args.timing, args.scale, log,
                   robot_model(args.robot), args.components, args.scene_hz,
                   args.segment_minutes * 60, args.wall_origin)

    @classmethod
    def banner(cls, args: argparse.Namespace) -> str:
        return f"{args.timing}, to {args.out}"


def _stream(recording_id: str) -> rr.RecordingStream:
    return rr.RecordingStream(APPLICATION, recording_id=recording_id)


def main(argv: list[str] | None = None) -> int:
    return node_main(RecorderService, argv, __doc__)


if __name__ == "__main__":
    raise SystemExit(main())
