"""Speed and energy bounded near the person's hand (NearHandParams): a target that jumps
next to a still hand never takes the TCP faster than the bound relative to it, while far
from the hand the arm reaches as fast as without the bound. Measured in MuJoCo (the
TCP site's velocity), not from what the controller computes."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from services.controller.kernel import _near_hand, near_hand_bound
from services.controller.stack import ControlStack, RobotState
from services.simbot.core import SimRobot
from shared import components as table
from shared import messages as m
from shared.geometry import matrix_to_pose
from shared.grasp import offset_grasp
from shared.kinematics import FrankaKinematics
from shared.params import SimbotParams, load_profile
from shared.robot import READY_Q

ISO_REDUCED_SPEED = 0.25  # m/s, ISO 10218-1
TICKS = 1500


def _profile(near_hand: bool):
    p = load_profile("authoritative", {"controller.near_hand.enabled": near_hand})
    return p.controller


def _reach(params, jump: np.ndarray, palm_offset: np.ndarray) -> tuple[float, float, float]:
    """(peak TCP speed m/s, its peak while within 20 cm of the hand, the final distance
    to where it heads m) of the arm pulled from the ready pose to its TCP + `jump`, the still
    hand's palm at the TCP + `palm_offset`."""
    sim = SimRobot(SimbotParams())
    stack = ControlStack(params, robot=sim.robot)
    kin = FrankaKinematics(sim.robot)
    grasp = kin.tcp_pose(READY_Q)
    grasp[:3, 3] += jump
    palm = np.eye(4)
    palm[:3, 3] = kin.tcp_pose(READY_Q)[:3, 3] + palm_offset
    grasp_pose, palm_pose = matrix_to_pose(grasp), matrix_to_pose(palm)
    site = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
    peak = peak_near = 0.0
    for k in range(TICKS):
        t = sim.time
        state = RobotState(t, k, sim.q, sim.dq, 0.08, False)
        target = m.HandTarget(stamp=t, grasp_pose=grasp_pose, twist=np.zeros(6),
                              palm_pose=palm_pose, tracking=True, object="banana")
        tick = stack.tick(state, target)
        sim.step(tick.tau)
        assert sim.reflex is None, sim.reflex.reason
        speed = float(np.linalg.norm(sim.tcp_twist[3:]))
        peak = max(peak, speed)
        hand_gap = np.linalg.norm(sim.data.site_xpos[site] - palm[:3, 3])
        if hand_gap - params.near_hand.hand_radius <= 0.20:
            peak_near = max(peak_near, speed)
    # Where the TCP heads: the grasp less the profile's offset alpha (the gripper module
    # would bring it to 0 once the arm is there).
    heading = offset_grasp(grasp, params.alpha)
    final = float(np.linalg.norm(sim.data.site_xpos[site] - heading[:3, 3]))
    return peak, peak_near, final


def test_a_target_jump_next_to_the_hand_stays_under_the_bound():
    # The grasp 25 cm ahead, the hand just beyond it: the whole reach is near the hand.
    jump, palm = np.array([0.25, 0.0, 0.0]), np.array([0.30, 0.0, 0.0])
    free_peak, _, _ = _reach(_profile(False), jump, palm)
    peak, peak_near, final = _reach(_profile(True), jump, palm)
    assert free_peak > 1.5 * ISO_REDUCED_SPEED  # without the bound it would arrive fast
    assert peak_near <= ISO_REDUCED_SPEED, f"{peak_near:.3f} m/s near the hand"
    assert final < 0.03  # and it still gets there


def test_far_from_the_hand_the_approach_is_as_fast_as_before():
    # The same reach, the hand 60 cm beyond the grasp (the bound starts at 40 cm).
    jump, palm = np.array([0.25, 0.0, 0.0]), np.array([0.95, 0.0, 0.0])
    free_peak, _, free_final = _reach(_profile(False), jump, palm)
    peak, _, final = _reach(_profile(True), jump, palm)
    assert peak == pytest.approx(free_peak, rel=0.02)
    assert final == pytest.approx(free_final, abs=0.002)


def test_the_bound_is_a_profile_value():
    params = _profile(True)
    slower = dataclasses.replace(params, near_hand=dataclasses.replace(params.near_hand,
                                                                       speed=0.10))
    jump, palm = np.array([0.25, 0.0, 0.0]), np.array([0.30, 0.0, 0.0])
    _, near_default, _ = _reach(params, jump, palm)
    _, near_slower, _ = _reach(slower, jump, palm)
    assert near_slower <= 0.10 + 0.03 < near_default


def test_a_pull_that_alone_fills_the_energy_bound_brakes_the_arm_to_a_standstill():
    """Near the hand, springs pulling so hard that pressing on would put the whole 0.49 J
    into the hand (F >= sqrt(2 k E), 271 N) leave no speed: the bound is 0 and the damper
    brakes; beyond `far` there is no bound at all."""
    params = _profile(True)
    nh = params.near_hand
    packed = table.pack(params)
    pull_full = math.sqrt(2 * nh.hand_stiffness * nh.energy)
    assert near_hand_bound(0.05, 1.01 * pull_full, packed) == 0.0
    assert 0.0 < near_hand_bound(0.05, 0.5 * pull_full, packed) <= nh.speed
    assert near_hand_bound(nh.far, 0.0, packed) == math.inf
    # The TCP at the origin moving at 0.1 m/s toward a palm 15 cm ahead (5 cm from the hand).
    hand = np.array([0.15, 0.0, 0.0, 0.0, 0.0, 0.0])
    wrench, out = np.zeros(6), np.zeros(table.FIXED)
    _near_hand(np.eye(4), hand, 0.1, 0.0, 0.0, np.array([1.01 * pull_full, 0.0, 0.0]),
               packed, wrench, out)
    assert table.tick_layout().view(out, "speed_bound") == 0.0
    # Its own speed and its closing speed, each 0.1 m/s over a bound of 0.
    force = table.tick_layout().view(out, "near_hand")
    assert force == pytest.approx([-2 * nh.damping * 0.1, 0.0, 0.0])
    assert wrench[:3] == pytest.approx(force)
