"""The compiled tick equals the interaction layer written plainly, component by component.

The reference below is the paper's Section III-A written once, in numpy, straight from
the equations: eq. (1) springs, eq. (2) dampers, eq. (3) Gaussian repulsors, each force
mapped to the joints through its own point Jacobian (J_i = Jv - [r_i]x Jw, tau = sum
J_i^T F_i), plus the joint damping, the joint-limit springs and gravity. The inputs are
those the controller saw in real episodes (recorded from run_episode), both profiles.
"""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from handover.episode import run_episode
from services.controller.core import Target, VmcController
from shared.kinematics import FrankaKinematics
from shared.params import load_profile
from shared.robot import PANDA_LIMITS

TOLERANCE = 1e-9


def skew(r):
    return np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def near_hand_force(nh, origin, v_tcp, palm, v_hand, pull):
    """The near-hand damper's force at the TCP, from NearHandParams' words."""
    d = max(np.linalg.norm(origin - palm) - nh.hand_radius, 0.0)
    if d >= nh.far:
        return np.zeros(3)
    u = min(max((d - nh.near) / (nh.far - nh.near), 0.0), 1.0)
    v_limit = nh.speed + u * (nh.far_speed - nh.speed)
    energy = nh.energy + u * (nh.far_energy - nh.energy)
    mu = 1.0 / (1.0 / nh.effective_mass + 1.0 / nh.hand_mass)
    kinetic = max(energy - (pull @ pull) / (2 * nh.hand_stiffness), 0.0)
    bound = min(v_limit, math.sqrt(2 * kinetic / mu))
    force = np.zeros(3)
    own = np.linalg.norm(v_tcp)
    if own > bound:  # its own speed
        force -= nh.damping * (own - bound) * v_tcp / own
    toward = (palm - origin) / np.linalg.norm(palm - origin)  # recorded TCPs: off the palm
    closing = (v_tcp - v_hand) @ toward
    if closing > bound:  # the speed at which it closes on the hand
        force -= nh.damping * (closing - bound) * toward
    return force


def reference_tick(params, kin, q, dq, width, target, grasp, tracking, alpha, shift,
                   add_gravity, shift_x=0.0):
    """tau_request (7,), the stored energy (J), the gripper points (3, 3) and the pair
    distances (3,) of one tick, from the equations, toward `grasp`: the target's grasp in
    the finger order and tilt its preparation chose at the hand frame's rate
    (tests/test_controller_core.py checks those choices)."""
    tcp, jac, gravity = kin.update(q, width)
    rot, origin = tcp[:3, :3], tcp[:3, 3]
    links = np.array([[0.0, params.link_length, 0.0], [0.0, -params.link_length, 0.0],
                      [0.0, 0.0, -params.base_offset]])
    tau, energy = np.zeros(7), 0.0
    gripper_points = np.array([origin + rot @ offset for offset in links])
    distances = np.zeros(3)

    def add_force(point, force):
        r = point - origin
        j_point = jac[:3] - skew(r) @ jac[3:]
        return j_point.T @ force

    if target is not None:
        pull_back = 0.0
        if params.funnel.enabled:  # FunnelParams' words: off the shifted approach axis
            off = grasp[:3, :3].T @ (origin - grasp[:3, 3]) - np.array([shift_x, shift, 0.0])
            beyond = math.hypot(off[0], off[1]) - params.funnel.radius
            pull_back = min(params.funnel.gain * max(beyond, 0.0), params.funnel.max_offset)
        base = (grasp[:3, 3] - (alpha + pull_back) * grasp[:3, 2] + shift * grasp[:3, 1]
                + shift_x * grasp[:3, 0])
        pull = np.zeros(3)
        for i, offset in enumerate(links):
            gripper = origin + rot @ offset
            lever_target = grasp[:3, :3] @ offset
            goal = base + lever_target
            p = goal - gripper
            d = np.linalg.norm(p)
            distances[i] = d
            force = np.zeros(3)
            for spring in (params.spring_main, params.spring_snap):
                if spring.fmax > 0:
                    force += spring.fmax * math.tanh(spring.k * d / spring.fmax) * p / d
                    pull += spring.fmax * math.tanh(spring.k * d / spring.fmax) * p / d
                    x = spring.k * d / spring.fmax
                    energy += spring.fmax ** 2 / spring.k * math.log(math.cosh(x))
            v_gripper = jac[:3] @ dq + np.cross(jac[3:] @ dq, rot @ offset)
            v_goal = target.twist[:3] + np.cross(target.twist[3:], lever_target) \
                if tracking else np.zeros(3)
            c = params.damper.c1 + params.damper.c2 * math.tanh(params.damper.beta * d)
            force += c * (v_goal - v_gripper)
            if not tracking:
                force -= params.lost_damping * v_gripper
            tau += add_force(gripper, force)
        if params.near_hand.enabled:
            v_hand = target.twist[:3] if tracking else np.zeros(3)
            tau += add_force(origin, near_hand_force(params.near_hand, origin, jac[:3] @ dq,
                                                     target.palm_position, v_hand, pull))
        alpha_fade = min(max(alpha / params.alpha, 0.0), 1.0) if params.alpha > 0 else 1.0
        fade = alpha_fade if params.repulsor_fade else 1.0
        pads = [origin + rot @ np.array([0.0, side * width / 2, 0.0]) for side in (1, -1)]
        fixed = [origin + rot @ np.array(o) for o in params.repelled_points]
        points = (pads if params.repel_pads else []) + fixed
        hand = params.hand_repulsors
        if hand.enabled and len(target.joints) == 26:
            k = hand.fmax * math.exp(0.5) / hand.sigma
            for centre in target.joints[[j for j in hand.joints if target.joint_valid[j]]]:
                for point in pads + fixed:  # the hand's spheres push the pads too
                    p = point - centre
                    g = math.exp(-(p @ p) / (2 * hand.sigma ** 2))
                    tau += add_force(point, alpha_fade * k * g * p)
                    energy += alpha_fade * k * hand.sigma ** 2 * g
        for rep in params.repulsors:
            if rep.placement == "toward_robot":
                direction = -np.array([target.palm_position[0], target.palm_position[1], 0.0])
                direction /= np.linalg.norm(direction)
            else:
                direction = target.palm_rotation @ (np.array(rep.axis)
                                                   / np.linalg.norm(rep.axis))
            centre = target.palm_position + rep.gamma * direction
            k = rep.fmax * math.exp(0.5) / rep.sigma
            for point in points:
                p = point - centre
                g = math.exp(-(p @ p) / (2 * rep.sigma ** 2))
                tau += add_force(point, fade * k * g * p)
                energy += fade * k * rep.sigma ** 2 * g
    tau += -np.array(params.joint_damping.max_torque) * np.tanh(dq / params.joint_damping.width)
    if params.joint_speed.enabled:
        bound = params.joint_speed.fraction * np.array(PANDA_LIMITS.dq_max)
        tau += -params.joint_speed.damping * np.maximum(np.abs(dq) - bound, 0.0) * np.sign(dq)
    lower = np.array(PANDA_LIMITS.q_min) + params.joint_limits.margin
    upper = np.array(PANDA_LIMITS.q_max) - params.joint_limits.margin
    excess = np.minimum(q - lower, 0.0) + np.maximum(q - upper, 0.0)
    tau += -params.joint_limits.stiffness * excess
    energy += 0.5 * params.joint_limits.stiffness * float(excess @ excess)
    if add_gravity:
        tau += gravity
    return tau, energy, gripper_points, distances


def recorded_ticks(monkeypatch, profile_name, obj, motion, seed, every=7):
    """(inputs, output) of every `every`-th controller tick of a real episode."""
    seen = []
    original = VmcController.step

    def recording(self, q, dq, width, target, tracking, alpha, shift, add_gravity,
                  braking=False, shift_x=0.0, posture=False):
        assert not braking  # a lockstep episode never loses its bridge
        assert not posture  # nor stalls (the posture push: tests/test_posture.py)
        out = original(self, q, dq, width, target, tracking, alpha, shift, add_gravity,
                       shift_x=shift_x)
        seen.append(((q.copy(), dq.copy(), width, target, tracking, alpha, shift,
                      add_gravity, shift_x), out))
        return out

    monkeypatch.setattr(VmcController, "step", recording)
    result = run_episode(obj, motion, seed, profile_name)
    monkeypatch.undo()
    assert result.success, "the recorded episode should be a whole handover"
    return seen[::every]


@pytest.mark.parametrize("profile_name, obj, motion, seed", [
    ("authoritative", "cardboard_box", "translation", 1),
    ("authoritative", "banana", "after_activation", 3),
    ("cooperative", "spoon", "rotation", 3),
    ("authoritative", "banana", "rotation", 8),
])
def test_the_compiled_tick_equals_the_plain_reference_on_recorded_episodes(
        monkeypatch, profile_name, obj, motion, seed):
    params = load_profile(profile_name).controller
    kin = FrankaKinematics()
    ticks = recorded_ticks(monkeypatch, profile_name, obj, motion, seed)
    kinds = {(inp[3] is not None, inp[4], inp[5] < params.alpha) for inp, _ in ticks}
    assert {(True, True, False), (True, True, True)} <= kinds  # approaching, closing in
    # The near-hand damper acted on some of them (the reference must cover it too).
    assert any(np.abs(out.near_hand).max() > 0.0 for _, out in ticks)
    # So did the approach funnel, while the gripper was off the approach axis (the
    # authoritative profile's; the cooperative one turns it off).
    assert any(out.funnel > 0.0 for _, out in ticks) == params.funnel.enabled
    # The hand's spheres sat at the skeleton's joints (not away: they pushed), the palm's
    # first; in the banana's rotation a finger swings at the gripper and they push hard.
    n_palm = len(params.repulsors)
    peak = max(np.abs(out.repulsor_forces[n_palm:]).max() for _, out in ticks)
    assert peak > (1.0 if (obj, motion, seed) == ("banana", "rotation", 8) else 0.0)
    for (q, dq, width, prepared, tracking, alpha, shift, add_gravity, shift_x), out in ticks:
        target = None if prepared is None else prepared.target
        grasp = None if prepared is None else prepared.grasp
        tau, energy, points, distances = reference_tick(
            params, kin, q, dq, width, target, grasp, tracking, alpha, shift, add_gravity,
            shift_x)
        scale = max(1.0, float(np.abs(tau).max()))
        assert np.allclose(out.tau_request, tau, rtol=0.0, atol=TOLERANCE * scale)
        assert out.energy == pytest.approx(energy, rel=0.0, abs=TOLERANCE * max(1.0, energy))
        assert np.allclose(out.gripper_points, points, rtol=0.0, atol=TOLERANCE)
        assert np.allclose(out.pair_distances, distances, rtol=0.0, atol=TOLERANCE)


def test_ticks_keep_no_memory():
    """Five thousand ticks leave the traced Python heap where it was: nothing is cached
    or appended per tick (a service runs for days)."""

    ctrl = VmcController(load_profile().controller)
    kin = ctrl.kin
    q = np.array([0.1, -0.7, 0.0, -2.3, 0.0, 1.6, 0.8])
    target = ctrl.prepare(Target(kin.tcp_pose(q) @ np.eye(4), np.zeros(6),
                                 np.array([0.5, 0.0, 0.3]), np.eye(3)), q)
    tracemalloc.start()
    for _ in range(50):
        ctrl.step(q, np.zeros(7), 0.08, target, True, 0.1, 0.0, True)
    before = tracemalloc.get_traced_memory()[0]
    for _ in range(5000):
        ctrl.step(q, np.zeros(7), 0.08, target, True, 0.1, 0.0, True)
    after = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    assert after - before < 20_000  # bytes: nothing kept per tick
