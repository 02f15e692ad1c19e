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

import math
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from shared.geometry import rotation_angle
from shared.kinematics import FrankaKinematics
from shared.robot import PANDA_LIMITS, READY_Q

LIMIT_MARGIN = 0.3  # rad: the joint-limit springs' margin (configs/profiles)
CLEARANCE = 0.10  # m: the robot starts at least this far from the hand, the object, the floor


@dataclass(frozen=True)
class StartPoseParams:
    """spread (rad): the largest change of each joint from the ready pose. The TCP stays
    in [x_range] x [-y_abs, y_abs] (m, base frame), below `below_z` for a start below the
    hand (within `below_xy` horizontally of the palm) and above `above_z` otherwise,
    `distance` (m) from the grasp point, and the gripper turned at most max_angle_deg from
    the grasp pose (the paper's theta_i: 69 +- 30 degrees; a gripper turned nearly upside
    down has no preferred way round)."""

    spread: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.2, 0.9, 1.2)
    x_range: tuple[float, float] = (0.25, 0.70)
    y_abs: float = 0.40
    below_z: float = 0.16
    below_xy: float = 0.25
    above_z: float = 0.40
    distance: tuple[float, float] = (0.25, 0.60)
    floor_clearance: float = 0.03
    max_angle_deg: float = 120.0


def is_below_seed(seed: int) -> bool:
    return seed % 2 == 0


def sample_start_pose(seed: int, palm: np.ndarray, grasp: np.ndarray,
                      collides: Callable[[np.ndarray], bool],
                      kinematics: FrankaKinematics | None = None,
                      params: StartPoseParams = StartPoseParams(),
                      tries: int = 200000) -> np.ndarray:
    """Joint angles (7,) for Experiment II's run `seed`: the palm pose and the grasp pose
    (4x4) of the offered object, and `collides(q)` True if the robot at q touches
    anything. The same seed gives the same pose."""
    kin = kinematics or FrankaKinematics()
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
        d = float(np.linalg.norm(p - grasp[:3, 3]))
        if not params.distance[0] <= d <= params.distance[1]:
            continue
        if math.degrees(rotation_angle(tcp[:3, :3].T @ grasp[:3, :3])) > params.max_angle_deg:
            continue
        if approach[0] < -0.3:  # a gripper facing back toward the robot's own base
            continue
        if not collides(q):
            return q
    raise RuntimeError(f"no collision-free start pose for seed {seed} in {tries} tries")


def scene_collision_test(model: mujoco.MjModel, robot_bodies: frozenset[int],
                         arm_qpos: np.ndarray,
                         clearance: float = CLEARANCE,
                         floor_clearance: float = 0.02) -> Callable[[np.ndarray], bool]:
    """collides(q): whether any robot geom at joints q comes closer than `clearance` (m)
    to any other collidable geom of the scene (the hand, the object), or closer than
    `floor_clearance` to the floor."""
    data = mujoco.MjData(model)
    body = model.geom_bodyid
    collidable = [g for g in range(model.ngeom)
                  if model.geom_contype[g] or model.geom_conaffinity[g]]
    robot = [g for g in collidable if int(body[g]) in robot_bodies]
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    others = [(g, floor_clearance if g == floor else clearance) for g in collidable
              if int(body[g]) not in robot_bodies]
    fromto = np.zeros(6)

    def collides(q: np.ndarray) -> bool:
        data.qpos[arm_qpos] = q
        mujoco.mj_forward(model, data)
        return any(mujoco.mj_geomDistance(model, data, a, b, c, fromto) < c
                   for a in robot for b, c in others)

    return collides
