"""The paper's handover metrics (Table I, Section V-B), from recorded VMC points.

A trial is recorded as the three gripper points and the three target points (rows left,
right, base, as shared.grasp.virtual_link_points places them; target points without the
offset alpha) at every tick, plus the tick at which the fingers closed. Distances use the
largest of the three pairs (or of the three points' paths); angles are the axis-angle of
the relative rotation between the frames the three points span.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.geometry import points_frame_angle


@dataclass(frozen=True)
class TableOneMetrics:
    """Units as in the paper's tables: s, cm, degrees."""

    t_a: float | None
    d_i: float
    L_r: float
    L_o: float
    e_d: float | None
    theta_i: float
    theta_r: float
    theta_o: float
    e_theta: float | None


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(points_frame_angle(a, b))


def _path_length(points: np.ndarray) -> float:
    """Largest path length (m) of the three points over the trial: points (N, 3, 3)."""
    steps = np.linalg.norm(np.diff(points, axis=0), axis=2)  # (N-1, 3)
    return float(steps.sum(axis=0).max())


def table_one(t: np.ndarray, gripper: np.ndarray, target: np.ndarray,
              close_index: int | None, t_start: float | None = None) -> TableOneMetrics:
    """Table I from times t (N,), gripper and target points (N, 3, 3) in m, and the tick
    at which the fingers closed on the object (None if they never did); the trial ends
    there. t_a counts from t_start, the robot's start (default: the first tick)."""
    t, gripper, target = np.asarray(t), np.asarray(gripper), np.asarray(target)
    if gripper.shape != target.shape or gripper.shape[1:] != (3, 3) or len(t) != len(gripper):
        raise ValueError("expected t (N,), gripper and target points (N, 3, 3)")
    end = len(t) - 1 if close_index is None else close_index
    g, o = gripper[: end + 1], target[: end + 1]
    gap = np.linalg.norm(g - o, axis=2).max(axis=1)  # largest pair distance per tick
    closed = close_index is not None
    return TableOneMetrics(
        t_a=float(t[end] - (t[0] if t_start is None else t_start)) if closed else None,
        d_i=100 * float(gap[0]),
        L_r=100 * _path_length(g),
        L_o=100 * _path_length(o),
        e_d=100 * float(gap[end]) if closed else None,
        theta_i=_angle_deg(g[0], o[0]),
        theta_r=_angle_deg(g[0], g[end]),
        theta_o=_angle_deg(o[0], o[end]),
        e_theta=_angle_deg(g[end], o[end]) if closed else None,
    )


def success_rate(successes: list[bool]) -> float:
    """SR (%) of a cell."""
    return 100.0 * sum(successes) / len(successes) if successes else 0.0
