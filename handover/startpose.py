"""Random robot start poses for Experiment II, drawn reproducibly from a seed.

Each pose is the Franka ready pose with every joint moved by a random amount, kept
`LIMIT_MARGIN` inside the joint limits (outside the joint-limit springs), with the TCP in
front of the robot and the gripper touching nothing. Even seeds put the TCP below the
hand (where the repulsive region must steer the gripper over the object, Fig. 5b), odd
seeds above it or beside it.

`sample_start_pose` is pure: the collision test is a function the caller passes in
(`scene_collision_test` builds one from the MuJoCo scene of a handover).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from shared.robot import PANDA_LIMITS, READY_Q, PandaKinematics

LIMIT_MARGIN = 0.3  # rad: the joint-limit springs' margin (configs/profiles)
CLEARANCE = 0.04  # m: the gripper starts at least this far from the hand and the object


@dataclass(frozen=True)
class StartPoseParams:
    """spread (rad): the largest change of each joint from the ready pose. The TCP stays
    in [x_range] x [-y_abs, y_abs] (m, base frame), below `below_z` for a start below the
    hand (within `below_xy` horizontally of the palm) and above `above_z` otherwise, and
    `distance` (m) from the grasp point."""

    spread: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.2, 0.9, 1.2)
    x_range: tuple[float, float] = (0.25, 0.70)
    y_abs: float = 0.40
    below_z: float = 0.18
    below_xy: float = 0.18
    above_z: float = 0.40
    distance: tuple[float, float] = (0.25, 0.60)
    floor_clearance: float = 0.05


def is_below_seed(seed: int) -> bool:
    return seed % 2 == 0


def sample_start_pose(seed: int, palm: np.ndarray, grasp_point: np.ndarray,
                      collides: Callable[[np.ndarray], bool],
                      kinematics: PandaKinematics | None = None,
                      params: StartPoseParams = StartPoseParams(),
                      tries: int = 20000) -> np.ndarray:
    """Joint angles (7,) for Experiment II's run `seed`: the palm pose (4x4) and grasp
    point (3,) of the offered object, and `collides(q)` True if the robot at q touches
    anything. The same seed gives the same pose."""
    kin = kinematics or PandaKinematics()
    rng = np.random.default_rng((seed, 0x5EED))
    q_min, q_max, _, _ = PANDA_LIMITS.arrays()
    lo, hi = q_min + LIMIT_MARGIN, q_max - LIMIT_MARGIN
    spread = np.array(params.spread)
    below = is_below_seed(seed)
    for _ in range(tries):
        q = np.clip(READY_Q + rng.uniform(-spread, spread), lo, hi)
        tcp = kin.tcp_pose(q)
        p, approach = tcp[:3, 3], tcp[:3, 2]
        if not (params.x_range[0] <= p[0] <= params.x_range[1] and abs(p[1]) <= params.y_abs):
            continue
        if below:
            near = np.linalg.norm(p[:2] - palm[:2, 3]) <= params.below_xy
            if not (near and params.floor_clearance <= p[2] <= params.below_z):
                continue
        elif p[2] < params.above_z:
            continue
        d = float(np.linalg.norm(p - grasp_point))
        if not params.distance[0] <= d <= params.distance[1]:
            continue
        if approach[0] < -0.3:  # a gripper facing back toward the robot's own base
            continue
        if not collides(q):
            return q
    raise RuntimeError(f"no collision-free start pose for seed {seed} in {tries} tries")


def scene_collision_test(model: mujoco.MjModel, robot_bodies: frozenset[int],
                         arm_qpos: np.ndarray,
                         clearance: float = CLEARANCE) -> Callable[[np.ndarray], bool]:
    """collides(q): whether the robot at q comes closer than `clearance` (m) to anything
    (the hand, the object, the floor). It changes the model's contact margins: pass a
    model compiled for this test only."""
    model.geom_margin[:] = 0.5 * clearance  # MuJoCo adds both geoms' margins
    data = mujoco.MjData(model)
    body = model.geom_bodyid

    def collides(q: np.ndarray) -> bool:
        data.qpos[arm_qpos] = q
        mujoco.mj_forward(model, data)
        for i in range(data.ncon):
            c = data.contact[i]
            if int(body[c.geom1]) in robot_bodies or int(body[c.geom2]) in robot_bodies:
                return True
        return False

    return collides
