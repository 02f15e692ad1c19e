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

import math

import mujoco
import numpy as np

from shared.geometry import rotation_vector

NEAR_HAND_M = 0.20  # "within 20 cm of the hand" (ISO 10218-1's reduced speed)
CLEARANCE_EVERY = 10  # ticks between exact clearance and nearness measurements (100 Hz)
FAR_M = 1.0  # clearances beyond this are not measured exactly
STILL_HAND = 0.05  # m/s, a hand point slower than this is still (GripperModuleParams)


class SafetyMeter:
    """Fed once per tick after the physics step (`update`), read at the end (`figures`)."""

    def __init__(self, sim, scene) -> None:
        self.sim, self.scene = sim, scene
        self.dq_max = np.array(sim.robot.limits.dq_max)
        self._arm = np.asarray(sim.ids.arm_dof)
        self._tcp = sim.tcp_site
        self._v = np.zeros(sim.model.nv)
        self._mv = np.zeros(sim.model.nv)
        self._palm: np.ndarray | None = None  # the hand's pose at the previous tick
        self._t: float | None = None
        self.clearance = FAR_M
        self.near = False  # the TCP within NEAR_HAND_M of the hand (at 100 Hz)
        self.peak_dq_ratio = 0.0
        self.peak_tcp_speed = 0.0
        self.peak_rel_speed = 0.0
        self.peak_rel_speed_still = 0.0
        self.peak_tcp_speed_near = 0.0
        self.peak_energy = 0.0
        self.min_clearance = FAR_M
        self._ticks = 0

    def update(self, t: float) -> None:
        """After the step that ended at t (the simulator's time)."""
        sim = self.sim
        palm = np.eye(4)
        palm[:3, :3] = sim.data.xmat[self.scene.hand].reshape(3, 3)
        palm[:3, 3] = sim.data.xpos[self.scene.hand]
        dq = sim.data.qvel[self._arm]
        self.peak_dq_ratio = max(self.peak_dq_ratio, float(np.max(np.abs(dq) / self.dq_max)))
        v_tcp = sim.tcp_twist[3:]
        tcp_speed = math.sqrt(float(v_tcp @ v_tcp))
        self.peak_tcp_speed = max(self.peak_tcp_speed, tcp_speed)
        tcp = sim.data.site_xpos[self._tcp]
        if self._ticks % CLEARANCE_EVERY == 0:
            self.clearance = self.scene.clearance(FAR_M)
            self.min_clearance = min(self.min_clearance, self.clearance)
            self.near = self.scene.distance_to_hand(tcp) <= NEAR_HAND_M
        self._ticks += 1
        if self.near and self._palm is not None and t > self._t:
            v_hand = self._hand_velocity_at(tcp, palm, t)
            gap = v_tcp - v_hand
            rel = math.sqrt(float(gap @ gap))
            self.peak_rel_speed = max(self.peak_rel_speed, rel)
            if float(v_hand @ v_hand) < STILL_HAND * STILL_HAND:
                self.peak_rel_speed_still = max(self.peak_rel_speed_still, rel)
            self.peak_tcp_speed_near = max(self.peak_tcp_speed_near, tcp_speed)
            self.peak_energy = max(self.peak_energy, self._arm_energy(dq))
        self._palm, self._t = palm, t

    def _hand_velocity_at(self, point: np.ndarray, palm: np.ndarray, t: float) -> np.ndarray:
        """The velocity of the hand's point at `point`, from the last tick's pose."""
        dt = t - self._t
        before = self._palm
        v = (palm[:3, 3] - before[:3, 3]) / dt
        if palm[:3, :3].tobytes() == before[:3, :3].tobytes():
            return v  # not turning (most ticks): no rotation to take apart
        omega = before[:3, :3] @ rotation_vector(before[:3, :3].T @ palm[:3, :3]) / dt
        return v + np.cross(omega, point - palm[:3, 3])

    def _arm_energy(self, dq: np.ndarray) -> float:
        # The arm's joints moving, everything else still: 1/2 v^T M v.
        self._v[self._arm] = dq
        mujoco.mj_mulM(self.sim.model, self.sim.data, self._mv, self._v)
        return 0.5 * float(self._v @ self._mv)

    def figures(self) -> dict:
        reflex = self.sim.reflex
        return {"peak_dq_ratio": round(self.peak_dq_ratio, 4),
                "peak_tcp_speed": round(self.peak_tcp_speed, 4),
                "peak_rel_speed_near_hand": round(self.peak_rel_speed, 4),
                "peak_rel_speed_near_still_hand": round(self.peak_rel_speed_still, 4),
                "peak_tcp_speed_near_hand": round(self.peak_tcp_speed_near, 4),
                "peak_kinetic_energy_near_hand": round(self.peak_energy, 4),
                "min_hand_clearance": round(self.min_clearance, 4),
                "reflex": None if reflex is None else reflex.reason}
