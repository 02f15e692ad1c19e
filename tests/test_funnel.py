"""The approach funnel (issue 13, docs/safety.md 4e): a gripper off the grasp's approach
axis heads for a target pulled back along it, so that it comes around the object from
behind the pre-grasp instead of across it at the object's depth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from handover.episode import run_episode
from services.controller.core import Target, VmcController
from shared.params import ConfigError, FunnelParams
from shared.robot import READY_Q

ALPHA = 0.10


def controller(profile, kinematics, **funnel) -> VmcController:
    params = dataclasses.replace(profile.controller, symmetric_grasp=False, grasp_tilt=False,
                                 funnel=FunnelParams(**funnel))
    return VmcController(params, kinematics)


def grasp_off_axis(kinematics, across: float, along: float, depth: float) -> np.ndarray:
    """A grasp turned as the TCP at READY_Q, placed so that the TCP sits `across` (its x),
    `along` (its y, the finger travel) and `depth` (its z, behind it) from it (m)."""
    tcp = kinematics.tcp_pose(READY_Q)
    grasp = tcp.copy()
    grasp[:3, 3] = tcp[:3, 3] - tcp[:3, :3] @ np.array([across, along, depth])
    return grasp


def tick(ctrl, grasp, shift=0.0, shift_x=0.0):
    target = ctrl.prepare(Target(grasp, np.zeros(6), grasp[:3, 3] + [0.0, 0.0, -0.1],
                                 np.eye(3)), READY_Q)
    return ctrl.step(READY_Q, np.zeros(7), 0.08, target, True, ALPHA, shift, True,
                     shift_x=shift_x)


def test_a_gripper_off_the_approach_axis_heads_for_a_target_pulled_back_along_it(
        profile, kinematics):
    ctrl = controller(profile, kinematics, gain=0.5, radius=0.05, max_offset=0.30)
    grasp = grasp_off_axis(kinematics, 0.12, 0.16, -0.02)  # 20 cm off the axis
    out = tick(ctrl, grasp)
    assert out.funnel == pytest.approx(0.5 * (0.20 - 0.05))
    # The target points ride on the grasp pulled back by alpha and the funnel, and the
    # headset's preview shows that pose.
    back = ALPHA + out.funnel
    heading = out.heading_pose(ALPHA)
    assert np.allclose(heading[:3, 3], grasp[:3, 3] - back * grasp[:3, 2])
    # (the link offsets (0, +-L, 0) and (0, 0, -base_offset) average to a third of it)
    centroid = heading[:3, 3] - heading[:3, 2] * ctrl.params.base_offset / 3
    assert np.allclose(out.target_points.mean(axis=0), centroid)


def test_on_the_axis_within_its_radius_or_turned_off_the_funnel_does_nothing(
        profile, kinematics):
    ctrl = controller(profile, kinematics, gain=0.5, radius=0.05)
    assert tick(ctrl, grasp_off_axis(kinematics, 0.0, 0.0, 0.30)).funnel == 0.0
    assert tick(ctrl, grasp_off_axis(kinematics, 0.03, 0.04, 0.0)).funnel == 0.0  # 5 cm
    # The axis moves with the gripper module's shifts: shifted onto the TCP, none.
    assert tick(ctrl, grasp_off_axis(kinematics, 0.0, 0.08, 0.0), shift=0.08).funnel == 0.0
    assert tick(ctrl, grasp_off_axis(kinematics, 0.08, 0.0, 0.0), shift_x=0.08).funnel == 0.0
    # Far off, no farther back than max_offset.
    assert tick(ctrl, grasp_off_axis(kinematics, 0.0, 0.9, 0.0)).funnel == pytest.approx(0.30)
    off = controller(profile, kinematics, enabled=False)
    assert tick(off, grasp_off_axis(kinematics, 0.12, 0.16, 0.0)).funnel == 0.0


def test_funnel_parameters_are_checked():
    with pytest.raises(ConfigError, match="gain"):
        FunnelParams(gain=-0.5)
    with pytest.raises(ConfigError, match="radius"):
        FunnelParams(radius=-0.01)


def test_a_gripper_that_would_come_across_the_box_at_its_depth_hands_over():
    """Box rotation seed 1005: the person's turn leaves the gripper 23 cm to the box's side
    at its depth; straight for the pre-grasp, a finger's back catches on the box's side at
    1.5 s and stays there until the 13 s timeout. With the funnel it comes around."""
    funnel = run_episode("cardboard_box", "rotation", 1005, "authoritative")
    assert funnel.success, (funnel.failure, funnel.failure_reason)
    straight = run_episode("cardboard_box", "rotation", 1005, "authoritative",
                           {"controller.funnel.enabled": False})
    assert straight.failure == "timeout"


def test_the_funnel_moves_the_target_no_faster_than_gain_times_the_tcp(profile, kinematics):
    """The funnel makes the target a function of the TCP (like alpha's ramp, a moving
    target, not a potential of q): its pull-back changes by at most gain times the TCP's
    own displacement, so the target never outruns the arm that moves it."""
    ctrl = controller(profile, kinematics, gain=0.5, radius=0.05, max_offset=0.30)
    rng = np.random.default_rng(3)
    for _ in range(40):
        a, b = rng.uniform(-0.4, 0.4, (2, 3))
        pa = tick(ctrl, grasp_off_axis(kinematics, *a)).funnel
        pb = tick(ctrl, grasp_off_axis(kinematics, *b)).funnel
        assert abs(pa - pb) <= 0.5 * np.linalg.norm(a - b) + 1e-12
