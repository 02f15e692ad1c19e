"""Handover outcome, judged as the HandoverSim benchmark judges it (DESIGN.md).

- The human releases the object once both finger pads have touched it for 0.1 s.
- Success: after the release, both fingers hold the object continuously for 0.5 s.
- Failure: any contact between the robot and the human hand ("contact"); the object
  dropped: after the release it is neither held by both fingers nor in the hand, and has
  fallen 5 cm below where it was released ("drop"); no success by 13 s ("timeout"); and,
  beyond HandoverSim, the arm stopped by one of the Franka's reflexes ("reflex", with its
  reason: services.simbot.reflex), as a real arm would stop there.
- t_a, the approach time (Table I): from the robot's start to the moment the fingers
  closed on the object, i.e. the start of the two-finger contact that led to the release.

Pure: `step` takes what the simulator saw at one tick and returns the outcome so far.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple


@dataclass(frozen=True)
class JudgeParams:
    release_after_s: float = 0.1
    hold_for_s: float = 0.5
    drop_height_m: float = 0.05
    timeout_s: float = 13.0


class Contacts(NamedTuple):
    """One tick of the simulator: time since the robot started (s), whether each finger
    pad touches the object, whether any robot body touches the human hand, the
    object's height (m), and the reflex that stopped the arm (its reason), if any."""

    t: float
    left_on_object: bool
    right_on_object: bool
    robot_touches_hand: bool
    object_height: float
    reflex: str | None = None


class Outcome(NamedTuple):
    """done, success, failure (None, "contact", "drop", "timeout" or "reflex"), t_a (s,
    or None), released (the human let go), the time of the verdict and, for a failure,
    its reason in words."""

    done: bool
    success: bool
    failure: str | None
    t_a: float | None
    released: bool
    t: float
    reason: str | None = None


class HandoverJudge:
    def __init__(self, params: JudgeParams = JudgeParams()) -> None:
        self.params = params
        self.both_since: float | None = None
        self.release_t: float | None = None
        self.release_height = 0.0
        self.t_a: float | None = None
        self.outcome: Outcome | None = None

    @property
    def released(self) -> bool:
        return self.release_t is not None

    def step(self, c: Contacts) -> Outcome:
        if self.outcome is not None:
            return self.outcome
        p = self.params
        both = c.left_on_object and c.right_on_object
        if both and self.both_since is None:
            self.both_since = c.t
        elif not both:
            self.both_since = None
        if c.robot_touches_hand:
            return self._end(c.t, False, "contact", "a robot body touched the hand")
        if c.reflex is not None:
            return self._end(c.t, False, "reflex", c.reflex)
        if not self.released and self.both_since is not None \
                and c.t - self.both_since >= p.release_after_s:
            self.release_t, self.release_height = c.t, c.object_height
            self.t_a = self.both_since
        if self.released:
            if self.both_since is not None and \
                    c.t - max(self.both_since, self.release_t) >= p.hold_for_s:
                return self._end(c.t, True, None)
            if not both and c.object_height < self.release_height - p.drop_height_m:
                return self._end(c.t, False, "drop",
                                 f"the object fell {p.drop_height_m * 100:.0f} cm")
        if c.t >= p.timeout_s:
            return self._end(c.t, False, "timeout", f"no handover in {p.timeout_s:.0f} s")
        return Outcome(False, False, None, self.t_a, self.released, c.t)

    def _end(self, t: float, success: bool, failure: str | None,
             reason: str | None = None) -> Outcome:
        self.outcome = Outcome(True, success, failure, self.t_a, self.released, t, reason)
        return self.outcome
