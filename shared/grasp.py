"""Grasp geometry of the Franka Hand: the three VMC points of a gripper or target frame,
the grasp pose offset toward the gripper base (alpha, Section III-A), the finger pads,
and the hand's half-turn symmetry: which way round to take a grasp, and its tilt
toward the arm."""

from __future__ import annotations

import math

import numpy as np

from shared.robot import FRANKA_HAND, PANDA_LIMITS, FrankaLimits


def virtual_link_points(tcp: np.ndarray, link_length: float,
                        base_offset: float = FRANKA_HAND.tcp_offset) -> np.ndarray:
    """The three VMC points of a gripper or target frame, rows (left, right, base).

    `tcp` is the 4x4 TCP pose. Two points sit at +-link_length (m) along the finger (y)
    axis, at the ends of the virtual rigid links; the third sits base_offset (m) behind
    the TCP along z (by default at the hand base, the flange, as the authors placed it).
    The same function places the gripper points on the robot and the target points on
    the grasp pose, so the pairs match by construction.
    """
    r, p = tcp[:3, :3], tcp[:3, 3]
    return np.stack(
        [p + link_length * r[:, 1], p - link_length * r[:, 1], p - base_offset * r[:, 2]]
    )


def virtual_link_offsets(link_length: float,
                         base_offset: float = FRANKA_HAND.tcp_offset) -> np.ndarray:
    """The three VMC points in the TCP frame itself, rows (left, right, base)."""
    return virtual_link_points(np.eye(4), link_length, base_offset)


def offset_grasp(grasp: np.ndarray, alpha: float, shift: float = 0.0,
                 shift_x: float = 0.0) -> np.ndarray:
    """The grasp pose translated by alpha (m) toward the gripper base (Section III-A):
    backward along its approach (z) axis; by shift (m) along the finger travel (y), the
    gripper module's sideways search after a blocked approach; and by shift_x (m) across
    the finger pads (x), its search after a grasp that closed on nothing. The
    controller's target points ride on this pose; the re-planning baseline's pre-grasp is
    this pose with alpha 0.2 m."""
    out = grasp.copy()
    out[:3, 3] -= alpha * grasp[:3, 2]
    if shift:
        out[:3, 3] += shift * grasp[:3, 1]
    if shift_x:
        out[:3, 3] += shift_x * grasp[:3, 0]
    return out


def fingertip_offsets(width: float) -> np.ndarray:
    """Finger pad centres in the TCP frame, rows (left, right), for an opening `width` (m)."""
    half = 0.5 * width
    return np.array([[0.0, half, 0.0], [0.0, -half, 0.0]])


# The Franka Hand is symmetric under a half turn about its z axis (the fingers swap): a
# grasp pose and this turn of it hold the object the same way.
HALF_TURN_Z = np.diag([-1.0, -1.0, 1.0, 1.0])
SWAP_BELOW = 0.1  # rad: the finger order in use is given up with less room than this ...
SWAP_ROOM = 0.3  # rad: ... for one that leaves joint 7 at least this much
# rad: a first order that turns the whole hand this much less than the other is taken
# when both leave joint 7 SWAP_ROOM (a flat wrench taken along its bar: 161 degrees one
# way, 90 the other; the long turn stalled the arm at joint 5's limit, 0 of 10).
SWAP_TURN_GAP = math.radians(30.0)


def wrist_turn(tcp_rotation: np.ndarray, grasp_rotation: np.ndarray) -> float:
    """Signed angle (rad, in (-pi, pi]) about the grasp's z axis from the TCP's finger
    axis (y) to the grasp's: about how far joint 7, whose axis is the hand's z, turns to
    line the fingers up."""
    # On floats: this runs once per hand frame inside the 1 kHz loop.
    r, g = tcp_rotation.tolist(), grasp_rotation.tolist()
    y0, y1, y2 = r[0][1], r[1][1], r[2][1]
    t0, t1, t2 = g[0][1], g[1][1], g[2][1]
    z0, z1, z2 = g[0][2], g[1][2], g[2][2]
    sine = (y1 * t2 - y2 * t1) * z0 + (y2 * t0 - y0 * t2) * z1 + (y0 * t1 - y1 * t0) * z2
    return math.atan2(sine, y0 * t0 + y1 * t1 + y2 * t2)


def hand_turns(tcp_rotation: np.ndarray, grasp_rotation: np.ndarray) -> tuple[float, float]:
    """(rad) The whole rotation from the TCP's orientation to the grasp's, and to the
    grasp's half turn about its z axis (the fingers swapped)."""
    # On floats: once per hand frame inside the 1 kHz loop. trace(R^T G) by columns; the
    # half turn negates G's first two.
    r, g = tcp_rotation.tolist(), grasp_rotation.tolist()
    cols = [r[0][c] * g[0][c] + r[1][c] * g[1][c] + r[2][c] * g[2][c] for c in range(3)]

    def angle(trace: float) -> float:
        return math.acos(max(-1.0, min(1.0, 0.5 * (trace - 1.0))))

    return angle(cols[0] + cols[1] + cols[2]), angle(cols[2] - cols[0] - cols[1])


def grasp_tilt(tcp_rotation: np.ndarray, grasp_rotation: np.ndarray, limit: float) -> float:
    """Signed angle (rad) about the grasp's y axis (the finger travel) from its approach
    axis (z) toward the TCP's, within +-limit: the tilt that meets the arm where the
    object allows it (CatalogObject.grasp_tilt). A turn about the finger axis keeps the
    pads on the same faces, and through the TCP point it keeps them where they were."""
    # On floats: this runs once per hand frame inside the 1 kHz loop.
    r, g = tcp_rotation.tolist(), grasp_rotation.tolist()
    along_x = g[0][0] * r[0][2] + g[1][0] * r[1][2] + g[2][0] * r[2][2]
    along_z = g[0][2] * r[0][2] + g[1][2] * r[1][2] + g[2][2] * r[2][2]
    return max(-limit, min(limit, math.atan2(along_x, along_z)))


def tilted(pose: np.ndarray, angle: float) -> np.ndarray:
    """pose turned by angle (rad) about its own y axis, through its origin."""
    c, s = math.cos(angle), math.sin(angle)
    return pose @ np.array([[c, 0.0, s, 0.0], [0.0, 1.0, 0.0, 0.0], [-s, 0.0, c, 0.0],
                            [0.0, 0.0, 0.0, 1.0]])


def swap_fingers(q7: float, tcp_rotation: np.ndarray, grasp_rotation: np.ndarray,
                 swapped: bool | None, limits: FrankaLimits = PANDA_LIMITS) -> bool:
    """Whether to take the grasp with the fingers swapped (grasp @ HALF_TURN_Z), for
    joint 7 at q7 (rad) and the TCP's rotation now. First (swapped None): the order that
    leaves joint 7 the more room to its limits once turned. Then the order in use is kept
    unless it would bring joint 7 within SWAP_BELOW of a limit and the other keeps
    SWAP_ROOM: a swap turns the wrist the other way, which costs time. A first choice
    where both orders leave SWAP_ROOM takes the one that turns the whole hand less, if
    by SWAP_TURN_GAP: joint 7's room does not see the arm's other joints turning."""
    turn = wrist_turn(tcp_rotation, grasp_rotation)
    other = turn - math.pi if turn > 0 else turn + math.pi
    lo, hi = limits.q_min[6], limits.q_max[6]

    def room(a: float) -> float:
        return min(q7 + a - lo, hi - q7 - a)

    if swapped is None:
        if min(room(turn), room(other)) >= SWAP_ROOM:
            as_is, half_turned = hand_turns(tcp_rotation, grasp_rotation)
            if abs(as_is - half_turned) >= SWAP_TURN_GAP:
                return half_turned < as_is
        return room(other) > room(turn)
    now, alternative = (other, turn) if swapped else (turn, other)
    if room(now) < SWAP_BELOW and room(alternative) > SWAP_ROOM:
        return not swapped
    return swapped
