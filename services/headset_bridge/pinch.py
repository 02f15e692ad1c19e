"""Pinch detection: a held pinch of the thumb and index fingertips, where it was.

A calibration (calibration.py) takes one point per pinch: the index tip's position
averaged over the pinch while it is held, in the headset's frame (robot axes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.headset import INDEX_TIP, THUMB_TIP, HandFrame, unity_to_robot_vector


def fingertips(frame: HandFrame) -> tuple[np.ndarray, np.ndarray] | None:
    """(thumb tip, index tip) of a hand frame, headset frame in robot axes (m); None when
    the hand is not tracked or either tip is invalid."""
    if not frame.tracked or not (frame.valid[THUMB_TIP] and frame.valid[INDEX_TIP]):
        return None
    return (unity_to_robot_vector(frame.joints[THUMB_TIP, :3]),
            unity_to_robot_vector(frame.joints[INDEX_TIP, :3]))


@dataclass(frozen=True)
class PinchParams:
    """A pinch closes when the thumb and index tips come within close_m (m) and opens
    again beyond open_m (the gap between the two keeps a wavering pinch one pinch); it
    counts once held for min_hold_s (s), which a finger brushing past is not."""

    close_m: float = 0.015
    open_m: float = 0.035
    min_hold_s: float = 0.15


@dataclass(frozen=True, eq=False)
class PinchEvent:
    """A held pinch: the time (s) it counted, the time it closed, and the index tip's
    position (3,) averaged over the held window (samples positions)."""

    t: float
    t_closed: float
    index_tip: np.ndarray
    samples: int


class PinchDetector:
    """One event per pinch, at the moment it has been held min_hold_s."""

    def __init__(self, params: PinchParams = PinchParams()) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        """Forget any pinch in progress (the hand was lost)."""
        self._closed_at: float | None = None
        self._held: list[np.ndarray] = []
        self._reported = False

    def update(self, t: float, thumb_tip, index_tip) -> PinchEvent | None:
        """Feed the tips' positions (m, any one frame) at time t (s)."""
        thumb, index = np.asarray(thumb_tip, float), np.asarray(index_tip, float)
        if not (np.isfinite(thumb).all() and np.isfinite(index).all()) \
                or (self._closed_at is not None and t < self._closed_at):
            self.reset()
            return None
        gap = float(np.linalg.norm(thumb - index))
        if self._closed_at is None:
            if gap >= self.params.close_m:
                return None
            self._closed_at = t
        elif gap > self.params.open_m:
            self.reset()
            return None
        if self._reported:
            return None
        self._held.append(index)
        if t - self._closed_at < self.params.min_hold_s:
            return None
        self._reported = True
        return PinchEvent(t, self._closed_at, np.mean(self._held, axis=0), len(self._held))
