"""The rows of a recording waiting to go out, and how they go: one buffer per entity sent
as columns (`send_columns`) at each flush, the 3D scene kept at the rate a viewer shows,
and series that hold their value kept as exact steps.

Streams at 1 kHz are far too many for one `log` call per message: every message becomes
one row appended to its entities' buffers, and `flush()` sends each buffer as columns,
indexed on the session's clock (`sim_time` in lockstep, stamps being simulation time;
`wall_time` in realtime, and in a lockstep replay of a capture taken on a wall clock) and
on `received`, the recorder's wall clock when the message arrived.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

import numpy as np
import rerun as rr

from services.recorder import layout as L
from services.recorder.draw import scalar_columns

WALL_TIME = "wall_time"
SCENE_HZ = 30.0  # the 3D scene's rows per second and entity: what a viewer shows
SCENE = ("/world/", L.ROBOT_JOINTS)  # the 3D scene's entities (the plots are /plots/)

Build = Callable[[list], rr.ComponentColumnList]


def _same(a, b) -> bool:
    """Are two samples of a series equal (lists of floats, or arrays of one shape)?"""
    if type(b) is list:
        return a == b
    return a.tobytes() == b.tobytes()


class _Buffer:
    """Rows of one entity waiting to go out: index values and one value per row."""

    __slots__ = ("build", "t", "received", "rows")

    def __init__(self, build: Build) -> None:
        self.build = build
        self.t: list[float] = []
        self.received: list[float] = []
        self.rows: list = []


class Rows:
    """Every entity's rows until the next flush. `timing`: "lockstep" (rows on sim_time)
    or "realtime" (on wall_time); `scene_hz`: the 3D scene's rows per second and entity
    (0: every message; the plots keep every message); `wall_origin`: in lockstep, the
    wall time (epoch s) of simulation time 0, to put rows on wall_time too (a replay of a
    capture taken then lines up with that session's recording)."""

    def __init__(self, timing: str, scene_hz: float = SCENE_HZ,
                 wall_origin: float | None = None) -> None:
        self.timing = timing
        self.timeline = "sim_time" if timing == "lockstep" else WALL_TIME
        self.wall_origin = wall_origin
        self._scene_period = 1.0 / scene_hz if scene_hz > 0 else 0.0
        self._scene_due: dict[str, float] = {}
        # The series kept as steps: path -> [last value added, the last sample since that
        # still had it (t, received) or None, the row builder].
        self._step: dict[str, list] = {}
        self.buffers: dict[str, _Buffer] = {}
        self.sent: Counter[str] = Counter()  # rows sent per entity, for reports and tests

    def add(self, path: str, build: Build, t: float, received: float, row) -> None:
        """One row of entity `path` (a scene entity: unless its rate is reached)."""
        if self._scene_period and path.startswith(SCENE) and not self.scene_due(path, t):
            return
        self.append(path, build, t, received, row)

    def scene_due(self, key: str, t: float) -> bool:
        """Is a row of the scene entity `key` (or of a group of entities that move
        together, such as the joints) due at t? If so, its next slot is taken."""
        due, period = self._scene_due.get(key), self._scene_period
        if not period:
            return True
        if due is not None and t < due:
            return False
        # The next row a period after this one's slot (no drift at 1 ms ticks), or after
        # this row if the stream paused.
        self._scene_due[key] = t + period if due is None or t - due >= period \
            else due + period
        return True

    def append(self, path: str, build: Build, t: float, received: float, row) -> None:
        """One row of entity `path`, whatever its rate."""
        buf = self.buffers.get(path)
        if buf is None:
            buf = self.buffers[path] = _Buffer(build)
        buf.t.append(t)
        buf.received.append(received)
        buf.rows.append(row)

    def scalars(self, path: str, t: float, received: float, values) -> None:
        self.add(path, scalar_columns, t, received, values)

    def steps(self, path: str, t: float, received: float, values,
              build: Build = scalar_columns) -> None:
        """A series kept exactly and, where it holds its value for stretches (alpha, the
        phase, a flag, a force that is zero until it acts, a value renewed at the
        headset's rate), cheaply: a row where the value changes, with the last sample of
        the old value before it (the plot draws the step where it happened), and the held
        value at each flush (the plot reaches the present). Every sample's value is the
        last row's at or before it; a series that changes every sample keeps every row."""
        step = self._step.get(path)
        if step is not None and _same(step[0], values):
            step[1] = (t, received)
            return
        if step is not None and step[1] is not None:
            self.add(path, step[2], *step[1], step[0])
        self._step[path] = [values, None, build]
        self.add(path, build, t, received, values)

    def pending(self) -> int:
        """Rows waiting in the fullest buffer."""
        return max((len(b.rows) for b in self.buffers.values()), default=0)

    def hold(self) -> bool:
        """Each held step value up to now, into its buffer; are any rows waiting?"""
        for path, step in self._step.items():
            if step[1] is not None:
                self.add(path, step[2], *step[1], step[0])
                step[1] = None
        return any(buf.rows for buf in self.buffers.values())

    def send(self, rec: rr.RecordingStream) -> None:
        """Every buffered row to `rec`, as columns (after `hold`)."""
        for path, buf in self.buffers.items():
            if not buf.rows:
                continue
            t = np.array(buf.t)
            indexes = [rr.TimeColumn("received", timestamp=np.array(buf.received))]
            if self.timing == "realtime":
                indexes.append(rr.TimeColumn(self.timeline, timestamp=t))
            else:
                indexes.append(rr.TimeColumn(self.timeline, duration=t))
                if self.wall_origin is not None:  # a replay, on its capture's wall clock
                    indexes.append(rr.TimeColumn(WALL_TIME, timestamp=self.wall_origin + t))
            rec.send_columns(path, indexes=indexes, columns=buf.build(buf.rows))
            self.sent[path] += len(buf.rows)
            buf.t, buf.received, buf.rows = [], [], []

    def restart(self) -> None:
        """A new recording: the scene's rate and every series start afresh."""
        self._scene_due.clear()
        self._step.clear()
