"""The VMC controller core on the real Panda model: tau = sum J^T F, offsets, limits."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.controller.components import VariableDamper
from services.controller.core import (
    Target,
    TorqueLimiter,
    VmcController,
    add_gravity,
    repulsor_centre,
)
from shared.grasp import HALF_TURN_Z, offset_grasp, virtual_link_points
from shared.params import FunnelParams, load_profile
from shared.robot import PANDA_LIMITS, READY_Q
from tests.conftest import offset_goal

WIDTH = 0.08


def tick(ctrl, q, dq, target, tracking, alpha, add_gravity, shift=0.0):
    """One tick with `target` prepared at q (as the stack does once per hand frame)."""
    prepared = None if target is None else ctrl.prepare(target, q)
    return ctrl.step(q, dq, WIDTH, prepared, tracking, alpha, shift, add_gravity)


def fixed_target(params):
    """The parameters with the approach funnel off: the target points where the grasp and
    the offsets put them, whatever the TCP (tests/test_funnel.py covers the funnel)."""
    return dataclasses.replace(params, funnel=FunnelParams(enabled=False))


def only(params, keep: str):
    """A controller parameter set with every component but `keep` switched off (the
    funnel too: it moves the target with the TCP, so no energy of q alone is its
    potential; see tests/test_funnel.py)."""
    off = dataclasses.replace
    c = fixed_target(params)
    c = off(c, spring_main=off(c.spring_main, fmax=0.0) if keep != "main" else c.spring_main)
    c = off(c, spring_snap=off(c.spring_snap, fmax=0.0) if keep != "snap" else c.spring_snap)
    c = off(c, repulsors=c.repulsors if keep == "repulsor" else ())
    c = off(c, hand_repulsors=c.hand_repulsors if keep == "hand" else
            off(c.hand_repulsors, enabled=False))
    c = off(c, joint_limits=off(c.joint_limits, stiffness=0.0) if keep != "limits"
            else c.joint_limits)
    return c


def joint_gradient(ctrl, q, target, alpha, h=1e-6):
    target = ctrl.prepare(target, q)
    grad = np.zeros(7)
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        grad[i] = (ctrl.virtual_energy(q + dq, WIDTH, target, alpha)
                   - ctrl.virtual_energy(q - dq, WIDTH, target, alpha)) / (2 * h)
    return grad


def gripper_point_velocities(kinematics, q, dq, offsets, h=1e-6):
    """Velocities (m/s) of the points fixed in the TCP frame at `offsets` (rows), moving
    along dq: a central difference of their positions, no Jacobian involved."""
    def points(q):
        tcp = kinematics.tcp_pose(q, WIDTH)
        return tcp[:3, 3] + offsets @ tcp[:3, :3].T

    return (points(q + h * dq) - points(q - h * dq)) / (2 * h)


@pytest.mark.parametrize("keep", ["main", "snap", "repulsor", "hand", "limits"])
def test_every_spring_torque_is_minus_its_energy_gradient_in_joint_space(
        keep, profile, kinematics, rng):
    """tau = sum J^T F equals -dE/dq, checked by finite differences on the Panda."""
    ctrl = VmcController(only(profile.controller, keep), kinematics)
    goal = offset_goal(kinematics)
    for _ in range(5):
        q = READY_Q + rng.normal(0.0, 0.3, 7)
        if keep == "limits":
            q[3] = PANDA_LIMITS.q_max[3] - 0.1  # inside joint 4's dead-zone margin
        # Put the repulsive sphere right next to the finger pads so it matters.
        tcp = kinematics.tcp_pose(q, WIDTH)
        palm = tcp[:3, 3] + np.array([0.25, 0.05, 0.02])
        # ... and the hand's, its joints scattered 2-6 cm from the pads and the hand body.
        joints = tcp[:3, 3] + rng.uniform(-0.06, 0.06, (26, 3))
        target = Target(goal, np.zeros(6), palm, np.eye(3), joints, np.ones(26, bool))
        out = tick(ctrl, q, np.zeros(7), target, True, 0.1, False)
        tau = out.tau_request - out.joint_damping
        grad = joint_gradient(ctrl, q, target, 0.1)
        assert np.abs(grad).max() > 1e-3, "the component under test exerts no torque"
        assert np.allclose(tau, -grad, atol=1e-5 * max(1.0, np.abs(grad).max()))


def test_pair_distances_and_points_follow_the_link_geometry(profile, kinematics):
    ctrl = VmcController(fixed_target(profile.controller), kinematics)
    goal = offset_goal(kinematics)
    target = Target(goal, np.zeros(6), goal[:3, 3], np.eye(3))
    out = tick(ctrl, READY_Q, np.zeros(7), target, True, 0.0, False)
    tcp = kinematics.tcp_pose(READY_Q, WIDTH)
    links = profile.controller.link_length, profile.controller.base_offset
    assert np.allclose(out.gripper_points, virtual_link_points(tcp, *links))
    assert np.allclose(out.target_points, virtual_link_points(goal, *links))
    assert np.linalg.norm(out.gripper_points[0] - out.gripper_points[1]) == \
        pytest.approx(2 * 0.45)


def test_alpha_moves_the_target_points_toward_the_gripper_base(profile, kinematics):
    ctrl = VmcController(profile.controller, kinematics)
    goal = offset_goal(kinematics)
    target = Target(goal, np.zeros(6), goal[:3, 3], np.eye(3))
    at = {a: tick(ctrl, READY_Q, np.zeros(7), target, True, a, False)
          for a in (0.0, 0.1)}
    shift = at[0.1].target_points - at[0.0].target_points
    approach = goal[:3, 2]  # the gripper's z axis points from its base to the fingers
    for row in shift:
        assert np.allclose(row, -0.1 * approach)
    assert np.allclose(offset_grasp(goal, 0.1)[:3, 3], goal[:3, 3] - 0.1 * approach)


def test_the_gripper_modules_shift_moves_the_target_points_along_the_finger_travel(
        profile, kinematics):
    ctrl = VmcController(fixed_target(profile.controller), kinematics)
    goal = offset_goal(kinematics)
    target = Target(goal, np.zeros(6), goal[:3, 3], np.eye(3))
    at = {s: tick(ctrl, READY_Q, np.zeros(7), target, True, 0.0, False, s)
          for s in (0.0, -0.01)}
    moved = at[-0.01].target_points - at[0.0].target_points
    for row in moved:  # the whole target slides sideways, unturned
        assert np.allclose(row, -0.01 * goal[:3, 1])
    assert not np.allclose(at[-0.01].tau_request, at[0.0].tau_request)


def test_repulsor_sits_gamma_in_front_of_the_hand_toward_the_robot(profile):
    params = dataclasses.replace(profile.controller.repulsors[0], placement="toward_robot")
    palm = np.array([0.6, 0.3, 0.4])
    centre = repulsor_centre(params, palm, np.eye(3))
    assert np.linalg.norm(centre - palm) == pytest.approx(params.gamma)
    assert centre[2] == pytest.approx(palm[2])
    assert np.linalg.norm(centre[:2]) < np.linalg.norm(palm[:2])  # closer to the robot


def test_the_tuned_repulsor_sits_under_the_palm(profile):
    # Palm up (palm frame z = base z): the sphere is gamma below the palm centre.
    params = profile.controller.repulsors[0]
    palm = np.array([0.55, 0.0, 0.30])
    centre = repulsor_centre(params, palm, np.eye(3))
    assert np.allclose(centre, palm - [0.0, 0.0, params.gamma])


def repulsor_tau(controller_params, alpha, tcp_below=True):
    """Torques of the repulsor alone, the gripper 12 cm under a sphere centre."""
    c = only(controller_params, "repulsor")
    c = dataclasses.replace(c, joint_damping=dataclasses.replace(c.joint_damping,
                                                                 max_torque=(0.0,) * 7))
    ctrl = VmcController(c)
    tcp = ctrl.kin.tcp_pose(READY_Q, WIDTH)
    rep = c.repulsors[0]
    # Place the palm so that the sphere centre sits 5 cm above the gripper's flange.
    flange = tcp[:3, 3] - 0.10 * tcp[:3, 2]
    palm = flange + np.array([0.0, 0.0, 0.05]) + rep.gamma * np.array([0.0, 0.0, 1.0])
    target = Target(tcp, np.zeros(6), palm, np.eye(3))
    out = ctrl.step(READY_Q, np.zeros(7), WIDTH, ctrl.prepare(target, READY_Q), True, alpha,
                    0.0, False)
    return out.tau_request, out.repulsor_forces[0]


def test_the_repulsor_pushes_the_hand_body_and_fades_with_alpha(profile):
    c = profile.controller
    tau_open, f_open = repulsor_tau(c, c.alpha)
    assert f_open[2] < -1.0  # the flange, under the sphere, is pushed down
    tau_half, f_half = repulsor_tau(c, 0.5 * c.alpha)
    assert np.allclose(f_half, 0.5 * f_open) and np.allclose(tau_half, 0.5 * tau_open)
    _, f_closed = repulsor_tau(c, 0.0)
    assert np.allclose(f_closed, 0.0)
    steady = dataclasses.replace(c, repulsor_fade=False)
    _, f_steady = repulsor_tau(steady, 0.0)
    assert np.allclose(f_steady, f_open)
    no_body = dataclasses.replace(c, repelled_points=(), repel_pads=True)
    _, f_pads = repulsor_tau(no_body, c.alpha)
    assert np.linalg.norm(f_pads) < np.linalg.norm(f_open)  # the pads are farther away


def test_cooperative_profile_is_authoritative_without_the_snap_spring_or_the_funnel():
    """... and with the hand-tuned springs, damper and closing it was judged with (the
    authoritative profile's are a study's, docs/tuning.md); stopped short, it asks the
    person, and closes within 2 cm (change 14); it backs off from every block, pressed or
    not (change 16)."""
    auth, coop = load_profile("authoritative"), load_profile("cooperative")
    assert coop.controller.spring_snap.fmax == 0.0
    assert auth.controller.funnel.enabled and not coop.controller.funnel.enabled
    hand_tuned = {"controller.spring_main.k": 40.0, "controller.spring_main.fmax": 20.0,
                  "controller.spring_snap.k": 300.0, "controller.damper.c1": 10.0,
                  "gripper.close_after_s": 1.0, "gripper.alpha_rate": 0.2}
    auth = load_profile("authoritative", hand_tuned)
    assert dataclasses.replace(coop.controller, spring_snap=auth.controller.spring_snap,
                               funnel=auth.controller.funnel) == auth.controller
    assert coop.gripper == dataclasses.replace(auth.gripper, ask_short_s=1.0,
                                               close_distance=0.02, preshape_margin=0.0,
                                               contact_torque=0.0)


def test_lost_tracking_holds_the_target_and_damps_harder(profile, kinematics):
    ctrl = VmcController(profile.controller, kinematics)
    goal = offset_goal(kinematics)
    twist = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    target = Target(goal, twist, goal[:3, 3], np.eye(3))
    dq = np.full(7, 0.2)
    tracked = tick(ctrl, READY_Q, dq, target, True, 0.1, False)
    lost = tick(ctrl, READY_Q, dq, target, False, 0.1, False)
    assert np.allclose(tracked.target_points, lost.target_points)  # the same target held
    assert np.allclose(tracked.spring_main, lost.spring_main)
    v_gripper = gripper_point_velocities(kinematics, READY_Q, dq, ctrl.link_offsets)
    # Lost: the damper ignores the target's velocity and resists the gripper's own motion
    # with c(|p|) + lost_damping.
    damper = VariableDamper(profile.controller.damper)
    c = damper.coefficient(np.linalg.norm(lost.target_points - lost.gripper_points, axis=1))
    expected = -(c + profile.controller.lost_damping)[:, None] * v_gripper
    assert np.allclose(lost.damper, expected)
    assert np.allclose(tracked.damper, c[:, None] * (twist[:3] - v_gripper))


def test_gravity_is_added_only_when_asked(profile, kinematics):
    ctrl = VmcController(profile.controller, kinematics)
    with_g = tick(ctrl, READY_Q, np.zeros(7), None, False, 0.1, True)
    without = tick(ctrl, READY_Q, np.zeros(7), None, False, 0.1, False)
    assert np.allclose(with_g.tau_request - without.tau_request, with_g.gravity)
    assert np.abs(with_g.gravity).max() > 10.0  # joint 4 carries the arm


def test_limiter_clips_to_torque_limits_and_rate_limits_every_tick():
    limiter = TorqueLimiter()
    limiter.reset(np.zeros(7))
    tau_max = np.array(PANDA_LIMITS.tau_max)
    request = np.array([500.0, -500.0, 0.3, 50.0, 20.0, -20.0, 0.0])
    sent = []
    for _ in range(200):
        tau, _ = limiter.limit(request)
        sent.append(tau)
    sent = np.array(sent)
    assert np.all(np.abs(sent) <= tau_max + 1e-12)
    assert np.all(np.abs(np.diff(sent, axis=0)) <= 1.0 + 1e-12)  # 1000 Nm/s at 1 kHz
    assert np.abs(sent[0]).max() <= 1.0
    assert sent[-1] == pytest.approx(np.clip(request, -tau_max, tau_max))


def test_limiter_never_passes_a_non_finite_request():
    limiter = TorqueLimiter()
    limiter.reset(np.full(7, 2.0))
    tau, changed = limiter.limit(np.array([np.nan, 0, 0, 0, 0, 0, 0]))
    assert changed and limiter.refused and np.all(tau == 2.0)
    tau, changed = limiter.limit(np.array([np.inf, 0, 0, 0, 0, 0, 0]))
    assert changed and limiter.refused and np.all(np.isfinite(tau))


def test_limiter_says_whether_it_changed_a_request_and_refuses_only_non_finite_ones():
    """What the stack counts as torque_clipped, and the driver reports as refused."""
    limiter = TorqueLimiter()
    limiter.reset(np.zeros(7))
    within = np.full(7, 0.5)  # inside the limits and half a tick's step
    tau, changed = limiter.limit(within)
    assert not changed and not limiter.refused and np.array_equal(tau, within)
    tau, changed = limiter.limit(within + 5.0)  # a jump past 1 Nm in one tick
    assert changed and not limiter.refused and np.allclose(tau, within + 1.0)
    tau, changed = limiter.limit(np.full(7, np.nan))
    assert changed and limiter.refused and np.allclose(tau, within + 1.0)
    tau, changed = limiter.limit(within + 1.5)
    assert not changed and not limiter.refused


def test_gravity_follows_the_robot_and_is_never_added_twice():
    assert add_gravity("auto", robot_adds_gravity=False) == (True, False)  # MuJoCo
    assert add_gravity("auto", robot_adds_gravity=True) == (False, False)  # a real Franka
    assert add_gravity("off", robot_adds_gravity=False) == (False, False)
    assert add_gravity("on", robot_adds_gravity=False) == (True, False)
    assert add_gravity("on", robot_adds_gravity=True) == (False, True)  # refused, reported


def test_a_symmetric_grasp_swaps_the_fingers_when_the_wrist_would_run_out_of_range(
        profile, kinematics):
    """From the ready pose (joint 7 at 0.79 rad), a grasp turned 2.2 rad about the hand's
    axis would need joint 7 at 2.99 rad, past its 2.90 limit; its half turn needs -0.95."""
    q_goal = READY_Q.copy()
    q_goal[6] += 2.2
    goal = kinematics.tcp_pose(q_goal, WIDTH)
    target = Target(goal, np.zeros(6), goal[:3, 3], np.eye(3))
    links = profile.controller.link_length, profile.controller.base_offset
    plain_ctrl = VmcController(dataclasses.replace(profile.controller, symmetric_grasp=False),
                               kinematics)
    plain = tick(plain_ctrl, READY_Q, np.zeros(7), target, True, 0.0, False)
    assert np.allclose(plain.target_points, virtual_link_points(goal, *links))
    ctrl = VmcController(profile.controller, kinematics)
    assert profile.controller.symmetric_grasp
    prepared = ctrl.prepare(target, READY_Q)
    assert prepared.swapped
    out = ctrl.step(READY_Q, np.zeros(7), WIDTH, prepared, True, 0.0, 0.0, False)
    assert np.allclose(out.grasp, goal @ HALF_TURN_Z)
    # The same grasp with the fingers' targets swapped; the base point stays.
    assert np.allclose(out.target_points, plain.target_points[[1, 0, 2]])
    assert np.allclose(out.heading_pose(0.0), out.grasp)  # what the headset shows
    # The stored energy at arming is the swapped target's, as the torques are.
    swapped = Target(out.grasp, np.zeros(6), goal[:3, 3], np.eye(3))
    assert ctrl.virtual_energy(READY_Q, WIDTH, prepared, 0.0) == pytest.approx(
        plain_ctrl.virtual_energy(READY_Q, WIDTH, plain_ctrl.prepare(swapped, READY_Q), 0.0))


def hand_sphere_forces(params, joints, alpha, valid=None):
    """The hand's spheres' forces (n, 3) with the palm 30 cm away and `joints` (or none),
    every one tracked unless `valid` says otherwise."""
    valid = np.ones(len(joints), bool) if valid is None else valid
    c = only(params, "hand")
    ctrl = VmcController(c)
    tcp = ctrl.kin.tcp_pose(READY_Q, WIDTH)
    target = Target(tcp, np.zeros(6), tcp[:3, 3] + [0.3, 0.0, 0.0], np.eye(3), joints, valid)
    out = ctrl.step(READY_Q, np.zeros(7), WIDTH, ctrl.prepare(target, READY_Q), True, alpha,
                    0.0, False)
    return out.repulsor_forces, out.repulsor_centres, tcp


def test_a_hand_sphere_pushes_the_finger_pad_away_from_a_joint_and_fades_with_alpha(profile):
    """A fingertip 2 cm beside the left finger pad pushes the gripper away from it, with
    the force eq. (3) gives; half as hard at half the open alpha, not at all at alpha 0;
    an untracked joint's sphere, and every one of a target without the skeleton, is away,
    pushing nothing."""
    c = profile.controller
    hand = c.hand_repulsors
    ctrl = VmcController(only(c, "hand"))
    tcp = ctrl.kin.tcp_pose(READY_Q, WIDTH)
    pad = tcp[:3, 3] + tcp[:3, 1] * WIDTH / 2
    joints = np.full((26, 3), 5.0)  # every joint far away but the index tip
    index_tip = hand.joints.index(10)
    joints[10] = pad + 0.02 * tcp[:3, 1]  # 2 cm outside the left pad
    forces, centres, _ = hand_sphere_forces(c, joints, c.alpha)
    assert np.allclose(centres[index_tip], joints[10])
    push = forces[index_tip]
    r = 0.02
    expected = hand.fmax * np.exp(0.5) / hand.sigma * r * np.exp(-r ** 2 / (2 * hand.sigma ** 2))
    # The left pad is pushed inward (-y of the TCP) by about that; the rest is farther.
    assert push @ -tcp[:3, 1] == pytest.approx(expected, rel=0.2)
    half, _, _ = hand_sphere_forces(c, joints, 0.5 * c.alpha)
    assert np.allclose(half, 0.5 * forces)
    closed, _, _ = hand_sphere_forces(c, joints, 0.0)
    assert np.allclose(closed, 0.0)
    none, away, _ = hand_sphere_forces(c, np.zeros((0, 3)), c.alpha)
    assert np.all(none == 0.0) and np.all(np.linalg.norm(away, axis=1) > 100.0)
    untracked = np.ones(26, bool)
    untracked[10] = False
    lost, where, _ = hand_sphere_forces(c, joints, c.alpha, untracked)
    assert np.all(lost[index_tip] == 0.0) and np.linalg.norm(where[index_tip]) > 100.0


@pytest.mark.parametrize("override, words", [
    ({"controller.hand_repulsors.joints": [1, 26]}, "OpenXR joint indices"),
    ({"controller.hand_repulsors.joints": [4, 4]}, "must not repeat"),
    ({"controller.hand_repulsors.sigma": 0.0}, "sigma = 0.0: must be > 0"),
    ({"controller.hand_repulsors.joints": list(range(16))}, "at most 16"),
])
def test_a_bad_hand_repulsor_setting_is_refused_naming_it(override, words):
    """16 spheres is what a diagnostics message carries: the palm's one plus 16 is one
    too many."""
    from shared.params import ConfigError

    with pytest.raises(ConfigError, match=words):
        load_profile("authoritative", override)
