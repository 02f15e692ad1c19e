"""How safely a simulated arm came to the person's hand: the figures of one handover.

Measured from the simulator's own state (MuJoCo's joints, the TCP site's velocity, the
hand's collision geometry), never from what the controller believes:
- `peak_dq_ratio`: the largest |dq_i| / dq_max_i of any joint (1.0 is the reflex);
- `peak_tcp_speed` (m/s): the TCP's largest linear speed;
- `peak_rel_speed_near_hand` (m/s): the TCP's largest speed relative to the hand (the
  velocity of the hand's point where the TCP is, the hand moved rigidly), while the TCP
  is within NEAR_HAND_M of the hand's palm, fingers or thumb. It counts the person's own
  moves: a hand swung at 1 m/s past a still gripper is 1 m/s;
- `peak_rel_speed_near_still_hand` (m/s): the same over the ticks where that hand point
  moves slower than STILL_HAND (the gripper module's "hand still"), so the robot's own;
- `peak_tcp_speed_near_hand` (m/s): the TCP's largest speed over the near ticks;
- `peak_kinetic_energy_near_hand` (J): the arm's largest kinetic energy, 1/2 dq^T M dq over
  the arm's joints, over the same ticks (the TCP near the hand);
- `min_hand_clearance` (m): the closest any robot collision geometry came to the hand's
  palm, fingers and thumb (0 is a touch);
- `reflex`: the reason of the Franka reflex that stopped the arm, or None.
"""

from __future__ import annotations

import mujoco
import numpy as np

from services.simbot.core import _as_slice
from shared.geometry import rotation_vector
from shared.jit import kernel

NEAR_HAND_M = 0.20  # "within 20 cm of the hand" (ISO 10218-1's reduced speed)
CLEARANCE_EVERY = 10  # ticks between exact clearance and nearness measurements (100 Hz)
FAR_M = 1.0  # clearances beyond this are not measured exactly
STILL_HAND = 0.05  # m/s, a hand point slower than this is still (GripperModuleParams)


class SafetyMeter:
    """Fed once per tick after the physics step (`update`), read at the end (`figures`).

    A tick records what the figures are made of (the joint speeds, the TCP's position and
    velocity, the hand's pose) into preallocated rows, and measures live only what the
    trajectory cannot give back afterwards: the clearance and the nearness (geometry
    queries, at 100 Hz) and the arm's kinetic energy while near (MuJoCo's mass matrix of
    that tick). `figures` computes the rest over the whole trial at once."""

    def __init__(self, sim, scene, capacity: int = 4096) -> None:
        self.sim, self.scene = sim, scene
        self.dq_max = np.array(sim.robot.limits.dq_max)
        self._arm_slice = _as_slice(sim.ids.arm_dof)
        self._tcp = sim.tcp_site
        self._hand = scene.hand
        self._v = np.zeros(sim.model.nv)
        self._mv = np.zeros(sim.model.nv)
        # One row a tick: t, dq (7), the TCP's linear velocity (3) and position (3), the
        # palm's position (3) and rotation (9), near, the energy if near.
        self._rows = np.zeros((capacity, ROW))
        self._ticks = 0
        self.clearance = FAR_M
        self.near = False  # the TCP within NEAR_HAND_M of the hand (at 100 Hz)
        self.min_clearance = FAR_M

    def update(self, t: float) -> None:
        """After the step that ended at t (the simulator's time)."""
        sim, k = self.sim, self._ticks
        if k == len(self._rows):
            self._rows = np.concatenate([self._rows, np.zeros_like(self._rows)])
        d = sim.data
        row = self._rows[k]
        arm = self._arm_slice
        _record(row, t, d.qvel, arm.start, sim.tcp_twist, d.site_xpos, self._tcp, d.xpos,
                d.xmat, self._hand)
        if k % CLEARANCE_EVERY == 0:
            self.clearance = self.scene.clearance(FAR_M)
            self.min_clearance = min(self.min_clearance, self.clearance)
            self.near = self.scene.distance_to_hand(row[TCP]) <= NEAR_HAND_M
        if self.near:
            row[NEAR] = 1.0
            if k > 0 and t > self._rows[k - 1, T]:  # the same ticks the figures count
                row[ENERGY] = self._arm_energy(row[DQ])
        self._ticks = k + 1

    def _arm_energy(self, dq: np.ndarray) -> float:
        # The arm's joints moving, everything else still: 1/2 v^T M v.
        self._v[self._arm_slice] = dq
        mujoco.mj_mulM(self.sim.model, self.sim.data, self._mv, self._v)
        return 0.5 * float(self._v @ self._mv)

    def figures(self) -> dict:
        rows = self._rows[:self._ticks]
        peaks = _peaks(rows, self.dq_max)
        reflex = self.sim.reflex
        return {"peak_dq_ratio": round(peaks["dq_ratio"], 4),
                "peak_tcp_speed": round(peaks["tcp_speed"], 4),
                "peak_rel_speed_near_hand": round(peaks["rel_speed"], 4),
                "peak_rel_speed_near_still_hand": round(peaks["rel_speed_still"], 4),
                "peak_tcp_speed_near_hand": round(peaks["tcp_speed_near"], 4),
                "peak_kinetic_energy_near_hand": round(peaks["energy"], 4),
                "min_hand_clearance": round(self.min_clearance, 4),
                "reflex": None if reflex is None else reflex.reason}


@kernel()
def _record(row, t, qvel, arm_start, tcp_twist, site_xpos, tcp, xpos, xmat, hand):
    """One tick's row (the columns below), copied in one call rather than six slices."""
    row[T] = t
    for i in range(_ARM_JOINTS):
        row[_DQ0 + i] = qvel[arm_start + i]
    for i in range(3):
        row[_V_TCP0 + i] = tcp_twist[3 + i]  # the twist's linear part
        row[_TCP0 + i] = site_xpos[tcp, i]
        row[_PALM_POS0 + i] = xpos[hand, i]
    for i in range(9):
        row[_PALM_ROT0 + i] = xmat[hand, i]


# The columns of a SafetyMeter row.
T, DQ, V_TCP, TCP = 0, slice(1, 8), slice(8, 11), slice(11, 14)
PALM_POS, PALM_ROT, NEAR, ENERGY = slice(14, 17), slice(17, 26), 26, 27
ROW = 28
_ARM_JOINTS, _DQ0, _V_TCP0, _TCP0 = DQ.stop - DQ.start, DQ.start, V_TCP.start, TCP.start
_PALM_POS0, _PALM_ROT0 = PALM_POS.start, PALM_ROT.start


def _peaks(rows: np.ndarray, dq_max: np.ndarray) -> dict:
    """The peaks of a trial's rows (see the module docstring)."""
    none = {"dq_ratio": 0.0, "tcp_speed": 0.0, "rel_speed": 0.0, "rel_speed_still": 0.0,
            "tcp_speed_near": 0.0, "energy": 0.0}
    if not len(rows):
        return none
    tcp_speed = np.sqrt(np.einsum("ij,ij->i", rows[:, V_TCP], rows[:, V_TCP]))
    peaks = dict(none, dq_ratio=float(np.max(np.abs(rows[:, DQ]) / dq_max)),
                 tcp_speed=float(np.max(tcp_speed)))
    # Near ticks with a previous pose an instant earlier: the hand's velocity is known.
    counted = np.flatnonzero(rows[1:, NEAR] > 0) + 1
    counted = counted[rows[counted, T] > rows[counted - 1, T]]
    if not len(counted):
        return peaks
    v_hand = _hand_velocity_at(rows[counted, TCP], rows[counted - 1], rows[counted])
    gap = rows[counted, V_TCP] - v_hand
    rel = np.sqrt(np.einsum("ij,ij->i", gap, gap))
    still = np.einsum("ij,ij->i", v_hand, v_hand) < STILL_HAND * STILL_HAND
    peaks.update(rel_speed=float(np.max(rel)),
                 rel_speed_still=float(np.max(rel[still], initial=0.0)),
                 tcp_speed_near=float(np.max(tcp_speed[counted])),
                 energy=float(np.max(rows[counted, ENERGY])))
    return peaks


def _hand_velocity_at(points: np.ndarray, before: np.ndarray, now: np.ndarray) -> np.ndarray:
    """The velocity of the hand's point at each of `points` (n, 3), from the rows of the
    tick before and of the tick: the hand moved rigidly between them."""
    dt = (now[:, T] - before[:, T])[:, None]
    v = (now[:, PALM_POS] - before[:, PALM_POS]) / dt
    turning = np.flatnonzero(np.any(now[:, PALM_ROT] != before[:, PALM_ROT], axis=1))
    for i in turning:  # the ticks where the hand turned (a rotation's, not a tremor's)
        r0 = before[i, PALM_ROT].reshape(3, 3)
        r1 = now[i, PALM_ROT].reshape(3, 3)
        omega = r0 @ rotation_vector(r0.T @ r1) / dt[i, 0]
        v[i] += np.cross(omega, points[i] - now[i, PALM_POS])
    return v
