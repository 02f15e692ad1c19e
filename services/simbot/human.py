"""How the simulated person moves the hand: minimum-jerk moves, triggers and tremor.

A `HandMotion` is the palm pose over time (s since the robot started): a start pose,
then moves, each a translation or a rotation about the palm centre with a minimum-jerk
profile (Flash and Hogan), plus physiological tremor. A move starts at a fixed time or
when triggered (for "a move after the gripper module activates", Experiment II).
"pull_away" moves the object as the fingers start to close. `sample_motion` draws the
paper's motion kinds from a seed: the same seed, the same
motion.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from shared.geometry import rodrigues, rodrigues_terms

# A test of the palm pose a move ends in (True: keep the move).
Reachable = Callable[[np.ndarray], bool]
MAX_DRAWS = 50  # moves drawn at most before a start pose counts as hopeless

MOTION_KINDS = ("still", "translation", "rotation", "after_activation", "pull_away",
                "random")


def min_jerk(s: float) -> tuple[float, float]:
    """Minimum-jerk position and its derivative (per unit s) for s in [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4


@dataclass
class Move:
    """A translation (m, base frame) or a rotation (axis in the base frame, angle in rad,
    about the palm centre), lasting `duration` s from `start` (None: until triggered)."""

    duration: float
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    angle: float = 0.0
    start: float | None = 0.0
    trigger: str = ""  # the event that starts it, when start is None

    @functools.cached_property
    def axis_terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The unit axis of a rotation and its rodrigues_terms, once per move (the axis
        does not change once the move is made)."""
        axis = self.axis / np.linalg.norm(self.axis)
        return (axis, *rodrigues_terms(axis))

    @functools.cached_property
    def _turns(self) -> dict[float, np.ndarray]:
        return {}

    def end_pose(self, pose: np.ndarray) -> np.ndarray:
        """The palm pose this move leaves `pose` in (as HandMotion applies it at s = 1)."""
        out = pose.copy()
        out[:3, 3] += self.translation
        if self.angle:
            out[:3, :3] = self.turn(1.0) @ out[:3, :3]
        return out

    def turn(self, s: float) -> np.ndarray:
        """The rotation at progress s (axis_angle_to_matrix of the unit axis); before and
        after the move it is constant, so that one is computed once."""
        _, k, kk = self.axis_terms
        if 0.0 < s < 1.0:
            return rodrigues(k, kk, s * self.angle)
        if s not in self._turns:
            self._turns[s] = rodrigues(k, kk, s * self.angle)
        return self._turns[s]


@dataclass(frozen=True)
class Tremor:
    """Physiological tremor: a few sinusoids around 8-12 Hz, `amplitude` m each axis."""

    amplitude: float = 0.0005
    frequencies: tuple[float, ...] = (8.3, 9.7, 11.2)
    phases: tuple[float, ...] = (0.0, 1.3, 2.9)

    @functools.cached_property
    def _waves(self) -> tuple[list[float], list[list[float]], float]:
        # (angular frequencies (n,), phases (n, 3), amplitude per sinusoid), as floats: the
        # same sums as written out per axis, by math.sin (the same libm as numpy's here, so
        # the same numbers), a third of the array expression's cost per tick.
        w = 2 * math.pi * np.array(self.frequencies)
        i = np.arange(len(self.frequencies))[:, None]
        phases = np.array(self.phases)[:, None] + 2.1 * np.arange(3)[None, :] + 0.7 * i
        return w.tolist(), phases.tolist(), self.amplitude / len(self.frequencies)

    def offset(self, t: float) -> tuple[list[float], list[float]]:
        """(position offset, velocity) at t, each (x, y, z)."""
        w, phases, a = self._waves
        position, velocity = [], []
        for axis in range(3):
            p = math.sin(w[0] * t + phases[0][axis])
            v = w[0] * math.cos(w[0] * t + phases[0][axis])
            for n in range(1, len(w)):
                p += math.sin(w[n] * t + phases[n][axis])
                v += w[n] * math.cos(w[n] * t + phases[n][axis])
            position.append(a * p)
            velocity.append(a * v)
        return position, velocity

    def position(self, t: float) -> list[float]:
        """The position offset at t alone (offset(t)[0])."""
        w, phases, a = self._waves
        out = []
        for axis in range(3):
            p = math.sin(w[0] * t + phases[0][axis])
            for n in range(1, len(w)):
                p += math.sin(w[n] * t + phases[n][axis])
            out.append(a * p)
        return out


class HandMotion:
    """The palm pose and twist over time."""

    def __init__(self, start_pose: np.ndarray, moves: list[Move] | None = None,
                 tremor: Tremor | None = None, kind: str = "still") -> None:
        self.start_pose = start_pose.copy()
        self.moves = list(moves or [])
        self.tremor = tremor
        self.kind = kind
        self._rest_key: tuple | None = None
        self._rest: tuple[np.ndarray, np.ndarray] = (self.start_pose, np.zeros(6))
        self._order: list[Move] | None = None

    def trigger(self, event: str, t: float) -> None:
        """Start every move waiting for `event`, at time t."""
        for move in self.moves:
            if move.start is None and move.trigger == event:
                move.start = t
                self._rest_key = self._order = None

    def add_move(self, move: Move) -> None:
        """A move decided on the way (a cooperative person bringing the object)."""
        self.moves.append(move)
        self._rest_key = self._order = None

    def _started(self) -> list[Move]:
        """The moves that have a start, in the order they start: kept until a trigger or
        an added move, the only changes to a start."""
        if self._order is None:
            self._order = sorted((m for m in self.moves if m.start is not None),
                                 key=lambda m: m.start)
        return self._order

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(palm pose 4x4, twist (6,): linear m/s, angular rad/s) at time t."""
        pose, twist = self._scripted(t)
        if self.tremor is not None:
            dp, dv = self.tremor.offset(t)
            pose = pose.copy()
            pose[:3, 3] += dp
            twist = twist.copy()
            twist[:3] += dv
        return pose, twist

    def palm(self, t: float) -> np.ndarray:
        """The palm pose at time t (pose(t)[0], without the twist: what the scene and
        the headset need every tick)."""
        pose, _ = self._scripted(t, with_twist=False)
        if self.tremor is not None:
            pose = pose.copy()
            pose[:3, 3] += self.tremor.position(t)
        return pose

    def _scripted(self, t: float,
                  with_twist: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """The pose and twist of the moves alone (the twist None during a move when not
        `with_twist`). Between moves they stay put: that pose and twist are computed once
        (most ticks of a handover)."""
        if self._rest_key is not None and self._rest_key[0] <= t < self._rest_key[1]:
            return self._rest  # between the same two move boundaries as last time
        moving = any(m.start is not None and m.start < t < m.start + m.duration
                     for m in self.moves)
        with_twist = with_twist or not moving  # a pose at rest is kept with its twist
        pose = self.start_pose.copy()
        twist = np.zeros(6) if with_twist else None
        for move in self._started():
            elapsed = t - move.start
            if elapsed <= 0.0:
                continue  # not started: s = 0 (min_jerk clamps), nothing to add
            s, ds = min_jerk(elapsed / move.duration)
            pose[:3, 3] += s * move.translation
            if move.angle:
                pose[:3, :3] = move.turn(s) @ pose[:3, :3]
            if with_twist:
                rate = ds / move.duration if 0.0 < elapsed < move.duration else 0.0
                twist[:3] += rate * move.translation
                if move.angle:
                    twist[3:] += rate * move.angle * move.axis_terms[0]
        if not moving:
            # Valid until the next boundary of a move (its start or end); a trigger or an
            # added move resets it.
            bounds = [b for m in self.moves if m.start is not None
                      for b in (m.start, m.start + m.duration)]
            lo = max((b for b in bounds if b <= t), default=-math.inf)
            hi = min((b for b in bounds if b > t), default=math.inf)
            if not any(m.start == lo for m in self.moves):  # not at a move's very start
                self._rest_key, self._rest = (lo, hi), (pose, twist)
        return pose, twist


# Where a person offers an object to the Panda: a box in front of the robot (palm centre,
# base frame, m). Sampled translations end inside it (the paper's moves stayed within the
# robot's reach; the Panda reaches about 0.85 m from its shoulder).
WORKSPACE = (np.array([0.40, -0.30, 0.15]), np.array([0.70, 0.30, 0.45]))


def _direction(rng: np.random.Generator) -> np.ndarray:
    # Mostly sideways and up/down in front of the robot, less toward or away from it.
    v = rng.normal(size=3) * np.array([0.5, 1.0, 0.7])
    return v / np.linalg.norm(v)


def sample_move(kind: str, rng: np.random.Generator, start: float | None = 0.0,
                trigger: str = "", origin: np.ndarray | None = None,
                reachable: Reachable | None = None) -> Move:
    """One move of the paper's ranges: translations 15-55 cm, rotations 10-50 degrees,
    over 0.5-1.5 s. A translation from `origin` (palm pose) ends in WORKSPACE; with
    `reachable`, a move is drawn again until the palm pose it ends in passes it (the
    paper's moves left the object where the robot could grasp it)."""
    for _ in range(MAX_DRAWS):
        move = _draw_move(kind, rng, start, trigger, origin)
        if reachable is None or origin is None or reachable(move.end_pose(origin)):
            return move
    raise ValueError(f"no {kind} from palm position {origin[:3, 3]} leaves the object "
                     f"within the robot's reach in {MAX_DRAWS} draws")


def _draw_move(kind: str, rng: np.random.Generator, start: float | None, trigger: str,
               origin: np.ndarray | None) -> Move:
    duration = float(rng.uniform(0.5, 1.5))
    if kind == "translation":
        lo, hi = WORKSPACE
        for _ in range(1000):
            shift = float(rng.uniform(0.15, 0.55)) * _direction(rng)
            end = None if origin is None else origin[:3, 3] + shift
            if end is None or np.all((end >= lo) & (end <= hi)):
                return Move(duration, translation=shift, start=start, trigger=trigger)
        raise ValueError(f"no translation of 15-55 cm from {origin[:3, 3]} stays in the "
                         "workspace")
    if kind == "rotation":
        angle = math.radians(float(rng.uniform(10.0, 50.0))) * float(rng.choice([-1, 1]))
        return Move(duration, axis=_direction(rng), angle=angle, start=start,
                    trigger=trigger)
    raise ValueError(f"move kind {kind!r}: translation or rotation")


def sample_motion(kind: str, start_pose: np.ndarray, seed: int, tremor: bool = True,
                  reachable: Reachable | None = None) -> HandMotion:
    """A motion of one of MOTION_KINDS, drawn from `seed`; with `reachable`, every move
    ends in a palm pose that passes it (sample_move)."""
    if kind not in MOTION_KINDS:
        raise ValueError(f"motion {kind!r}: one of {MOTION_KINDS}")
    rng = np.random.default_rng(seed)
    moves: list[Move] = []
    origin = start_pose
    if kind in ("translation", "rotation"):
        # right after the robot starts
        moves = [sample_move(kind, rng, origin=origin, reachable=reachable)]
    elif kind == "after_activation":
        moves = [sample_move(str(rng.choice(["translation", "rotation"])), rng, start=None,
                             trigger="gripper_active", origin=origin, reachable=reachable)]
    elif kind == "pull_away":  # the person moves the object as the fingers start closing
        moves = [sample_move("translation", rng, start=None, trigger="gripper_closing",
                             origin=origin, reachable=reachable)]
    elif kind == "random":
        t = 0.0
        for _ in range(int(rng.integers(2, 4))):
            move = sample_move(str(rng.choice(["translation", "rotation"])), rng, start=t,
                               origin=origin, reachable=reachable)
            moves.append(move)
            origin = move.end_pose(origin)
            t += move.duration + float(rng.uniform(0.3, 1.5))
    shake = Tremor(phases=tuple(rng.uniform(0, 2 * math.pi, 3))) if tremor else None
    return HandMotion(start_pose, moves, shake, kind)
