"""A session recorded as segments: one .rrd per handover, a new one every `rolling_s` (3
minutes) while none ends, and an index of them (index.csv) that `handover view DIR --list` reads.

The robot's meshes, the bulk of a recording's static content (8 MB for the Panda), and the
viewer layout are written once per session, to `<session start>-robot.rrd`, which every
segment of the session shares: the files share one recording id, so the viewer opened on
a segment and the model (as `handover view DIR` opens them) shows them as one recording;
a segment opened alone shows the viewer's own layout and no meshes.

A segment is written as `<start>-recording.rrd` while it is open and renamed when it
closes to `<start>-<object>-<outcome>.rrd` (start: the local wall time it opened,
YYYYmmdd-HHMMSS; outcome: success, failure-<why>, grasped on a real cell without a judge,
or idle for a rolling segment), and its row goes into the index. A recorder killed
mid-segment leaves that segment under its open name, readable up to its last flush;
`handover view DIR --list` shows it as unfinished. A closed segment is compacted (Rerun's
chunk compaction: a fifth smaller).
"""

from __future__ import annotations

import csv
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the index's readers (handover view) need no Rerun
    import rerun as rr

INDEX = "index.csv"
LAYOUT = "layout.rbl"  # the viewer layout of every segment of the directory
APPLICATION = "vmc-handover"  # the recordings' application id, which the layout is for
COLUMNS = ("start", "end", "file", "object", "motion", "outcome", "t_a", "failure", "model")
OPEN_SUFFIX = "-recording.rrd"
_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


@dataclass(frozen=True)
class Verdict:
    """How a segment ended: outcome "success", "failure", "grasped" or "idle"."""

    outcome: str = "idle"
    object: str = ""
    motion: str = ""
    t_a: float | None = None
    failure: str = ""


def stamp_text(wall: float) -> str:
    return time.strftime("%Y%m%d-%H%M%S", time.localtime(wall))


def iso(wall: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(wall))


def segment_name(start: float, verdict: Verdict) -> str:
    outcome = verdict.outcome + (f"-{verdict.failure}" if verdict.failure else "")
    parts = [stamp_text(start)] + [_UNSAFE.sub("_", p) for p in (verdict.object, outcome) if p]
    return "-".join(parts) + ".rrd"


class Segments:
    """Opens, closes and indexes the segments of one session in `directory`, through one
    recording stream whose file it changes at each segment.

    One stream for the whole session: Rerun 0.41 keeps about 0.2-0.3 MB of every
    RecordingStream ever made, and 1.5 MB of every default blueprint sent, after they
    are gone, so a stream or a blueprint per segment would grow without bound; moving
    one stream to a new file (its file sink replaced) frees the old file's footer
    entries, which the sink holds in memory (about 2 KB a chunk) until the file closes.
    The blueprint goes, once, into the model file, which `handover view` opens with every
    segment.

    `make_stream(recording_id)` makes that stream (no sink yet); `blueprint`: the viewer
    layout; `rolling_s`: a segment in which no handover ends closes after this long (0:
    never); `session`: the session's start (wall time)."""

    def __init__(self, directory: Path, make_stream: Callable[[str], rr.RecordingStream],
                 blueprint=None, rolling_s: float = 180.0,
                 session: float | None = None) -> None:
        self.directory = directory
        self.rolling_s = rolling_s
        self.blueprint = blueprint
        session = time.time() if session is None else session
        self.recording_id = f"handover-session-{stamp_text(session)}-{session:.6f}"
        self.model = f"{stamp_text(session)}-robot.rrd"
        self.stream = make_stream(self.recording_id)
        self.started = 0.0
        self.path: Path | None = None
        self.closed: list[Path] = []
        directory.mkdir(parents=True, exist_ok=True)
        self.index = directory / INDEX
        if not self.index.exists():
            with self.index.open("w", newline="") as f:
                csv.writer(f).writerow(COLUMNS)

    def write_model(self, log_model: Callable[[rr.RecordingStream], None]) -> Path:
        """The session's robot model file, written by `log_model(stream)`, and the
        viewer layout (LAYOUT, a blueprint file: the viewer applies a default blueprint
        sent in one file to the recordings of another only from a blueprint file); call
        it before the first segment starts."""
        path = self.directory / self.model
        self.stream.save(str(path), default_blueprint=self.blueprint)
        log_model(self.stream)
        self.stream.flush()
        if self.blueprint is not None:
            self.blueprint.save(APPLICATION, self.directory / LAYOUT)
        return path

    def start(self, wall: float) -> rr.RecordingStream:
        """A new segment, opened at wall time `wall` (the file before it closes)."""
        self.stream.flush()
        self.started = wall
        self.path = self.directory / (stamp_text(wall) + OPEN_SUFFIX)
        n = 1
        while self.path.exists():  # two segments in one second
            self.path = self.directory / f"{stamp_text(wall)}.{n}{OPEN_SUFFIX}"
            n += 1
        self.stream.save(str(self.path))
        return self.stream

    def due(self, wall: float) -> bool:
        """Has the open segment run its rolling length?"""
        return self.rolling_s > 0 and wall - self.started >= self.rolling_s

    def follow(self, core, wall: float, before_close: Callable[[], None] = lambda: None
               ) -> Path | None:
        """After each drain of the recorder `core` (services.recorder.core): once a
        handover has ended (its verdict recorded) or the open segment has run its rolling
        length, close it and go on in a new one; the closed segment's file, or None."""
        verdict = core.take_verdict()
        if verdict is None and not self.due(wall):
            return None
        before_close()
        core.flush(final=True)
        path, started = self.path, self.started
        core.restart(self.start(wall))  # the stream in its new file: the old one is done
        return self._index(path, started, wall, verdict or Verdict("idle", core.object))

    def finish(self, core, wall: float, verdict: Verdict,
               before_close: Callable[[], None] = lambda: None) -> Path:
        """Close the last segment with what `core` still holds, and the stream."""
        before_close()
        core.flush(final=True)
        self.stream.flush()
        self.stream.disconnect()  # writes the file's footer
        return self._index(self.path, self.started, wall, verdict)

    def _index(self, path: Path, started: float, wall: float, verdict: Verdict) -> Path:
        """Name a closed segment by its verdict and add its row to the index."""
        name = segment_name(started, verdict)
        final = self.directory / name
        n = 1
        while final.exists():
            final = self.directory / name.replace(".rrd", f".{n}.rrd")
            n += 1
        self._compact(path, final)
        t_a = "" if verdict.t_a is None else f"{verdict.t_a:.3f}"
        with self.index.open("a", newline="") as f:
            csv.writer(f).writerow((iso(started), iso(wall), final.name, verdict.object,
                                    verdict.motion, verdict.outcome, t_a, verdict.failure,
                                    self.model))
        self.closed.append(final)
        return final

    def _compact(self, path: Path, final: Path) -> None:
        """The closed segment `path` as `final`, its chunks merged by Rerun's own
        compaction where that makes it smaller (a second of each entity is a chunk while
        recording, each with about 1 KB of framing: a fifth of the file). Written beside
        it, then put in its place: a recorder killed meanwhile leaves the segment as it
        was recorded."""
        import rerun.chunk as rc

        partial = final.with_name(final.name + ".partial")
        try:
            # (The footer must be there: a file its sink has not finished is not read.)
            store = rc.RrdReader(path).store().stream().collect(
                optimize=rc.OptimizationProfile.OBJECT_STORE)
            store.write_rrd(partial, application_id=APPLICATION,
                            recording_id=self.recording_id)
            # (The scene at full rate, --scene-hz 0, comes out larger: it stays as it was.)
            smaller = partial.stat().st_size < path.stat().st_size
        except (OSError, ValueError, RuntimeError):  # as it was recorded, uncompacted
            smaller = False
        if smaller:
            partial.replace(final)
            path.unlink()
        else:
            partial.unlink(missing_ok=True)
            path.rename(final)


@dataclass(frozen=True)
class Entry:
    """A segment as the index (or, unfinished, its open name) has it."""

    start: str
    end: str
    file: str
    object: str
    motion: str
    outcome: str
    t_a: str
    failure: str
    model: str = ""

    @property
    def failed(self) -> bool:
        return self.outcome == "failure"


def read_index(directory: Path) -> list[Entry]:
    """The segments of a recording directory, in order: the index's rows, then any
    segment left open by a recorder that was stopped (outcome "unfinished")."""
    index = directory / INDEX
    if not index.is_file():
        raise FileNotFoundError(f"{directory}: no {INDEX} (not a segmented recording)")
    with index.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if rows and set(rows[0]) != set(COLUMNS):
        raise ValueError(f"{index}: columns {list(rows[0])}, expected {list(COLUMNS)}")
    entries = [Entry(**row) for row in rows]
    for path in sorted(directory.glob("*" + OPEN_SUFFIX)):
        start = path.name[:15]
        wall = time.mktime(time.strptime(start, "%Y%m%d-%H%M%S"))
        entries.append(Entry(iso(wall), iso(path.stat().st_mtime), path.name, "", "",
                             "unfinished", "", "", _model_before(directory, start)))
    return entries


def _model_before(directory: Path, start: str) -> str:
    """The model file of the session a segment that opened at `start` belongs to: the
    newest one written before it."""
    models = [p.name for p in sorted(directory.glob("*-robot.rrd")) if p.name[:15] <= start]
    return models[-1] if models else ""


def covering(entries: list[Entry], clock_time: str) -> list[Entry]:
    """The segments whose span holds a time of day "HH:MM" or "HH:MM:SS" (on any day),
    or a full "YYYY-mm-ddTHH:MM[:SS]"."""
    if "T" in clock_time:
        key = clock_time if clock_time.count(":") == 2 else clock_time + ":00"
        return [e for e in entries if e.start <= key <= e.end]
    if not re.fullmatch(r"\d{1,2}:\d{2}(:\d{2})?", clock_time):
        raise ValueError(f"--at {clock_time!r}: a time of day HH:MM[:SS] or "
                         "YYYY-mm-ddTHH:MM[:SS]")
    parts = clock_time.split(":")
    key = f"{int(parts[0]):02d}:{parts[1]}:{parts[2] if len(parts) > 2 else '00'}"
    found = []
    for e in entries:
        day_start, day_end = e.start[:10], e.end[:10]
        if e.start <= f"{day_start}T{key}" <= e.end or e.start <= f"{day_end}T{key}" <= e.end:
            found.append(e)
    return found
