"""The compiled 1 kHz tick of the VMC interaction layer (Section III-A/B).

`vmc_tick` is one numba function over flat arrays that allocates nothing: it places the
gripper points, target points and repelled points, applies every component's law from
services.controller.components (the only implementation of each), gathers
tau = sum_i J_i^T F_i as one wrench at the TCP, adds joint damping, the joint-limit
springs and (if asked) gravity, and writes the stored virtual energy, all into one output
buffer, laid out as shared.components derives it from the components' declarations. The
headset-rate work (the grasp pose in its finger order, the target points' levers and
velocities, the repulsor centres) is done once per hand frame by VmcController.prepare
and comes in as arrays.
"""

from __future__ import annotations

import math

from services.controller import components
from services.controller.components import (
    damper_coefficient,
    joint_damper_torque,
    joint_speed_brake,
    limit_excess,
    repulsor_energy,
    repulsor_gain,
    spring_energy,
    spring_scale,
)
from shared import components as table
from shared.components import FIXED, offset, slot, slot_names
from shared.jit import kernel
from shared.params import FunnelParams, NearHandParams
from shared.params import controller as declarations

# The parameter vector's slots and the output buffer's offsets, from the components'
# declarations (shared.components). numba reads them as constants: the kernels' caches
# follow the files they come from (DEPENDS).
P_LOST, P_FADE_ALPHA = slot("lost_damping"), slot("alpha")
P_K_MAIN, P_F_MAIN = slot("spring_main.k"), slot("spring_main.fmax")
P_K_SNAP, P_F_SNAP = slot("spring_snap.k"), slot("spring_snap.fmax")
P_C1, P_C2, P_BETA = slot("damper.c1"), slot("damper.c2"), slot("damper.beta")
P_JD_WIDTH, P_JL_STIFFNESS = slot("joint_damping.width"), slot("joint_limits.stiffness")
(P_NH_ON, P_NH_SPEED, P_NH_ENERGY, P_NH_NEAR, P_NH_FAR, P_NH_FAR_SPEED, P_NH_FAR_ENERGY,
 P_NH_RADIUS, P_NH_DAMPING, P_NH_MASS, P_NH_HAND_MASS, P_NH_HAND_K) = (
    slot(f"near_hand.{s}") for s in NearHandParams.KERNEL.slots)
P_JS_DAMPING = slot("joint_speed.damping")
P_FN_GAIN, P_FN_RADIUS, P_FN_MAX = (slot(f"funnel.{s}") for s in FunnelParams.KERNEL.slots)
N_PARAMS = len(slot_names())
O_TAU, O_GRAVITY, O_DAMPING, O_LIMIT = (offset(n) for n in (
    "tau_request", "gravity", "joint_damping", "joint_limit"))
O_SPEED_BRAKE, O_LIMIT_MAX, O_ENERGY = (offset(n) for n in (
    "joint_speed", "joint_limit_max", "energy"))
O_MAIN, O_SNAP, O_DAMPER = offset("spring_main"), offset("spring_snap"), offset("damper")
O_GRIPPER, O_TARGET, O_PAIR = (offset(n) for n in (
    "gripper_points", "target_points", "pair_distances"))
O_TCP, O_FUNNEL = offset("tcp"), offset("funnel")
O_HAND_DISTANCE, O_SPEED_BOUND, O_NEAR_HAND = (offset(n) for n in (
    "hand_distance", "speed_bound", "near_hand"))
DEPENDS = (components, table, declarations)  # what the kernels' caches follow
NO_BOUND = -1.0  # the speed bound's part beyond `far`, where there is none
EPS_M = 1e-9  # m: nearer the palm centre than this, the TCP has no direction to it


@kernel(*DEPENDS)
def _rotate(tcp, offset_row, out3):
    """out3 = R offset (the TCP-frame offset in base-aligned axes)."""
    for a in range(3):
        out3[a] = (tcp[a, 0] * offset_row[0] + tcp[a, 1] * offset_row[1]
                   + tcp[a, 2] * offset_row[2])


@kernel(*DEPENDS)
def _funnel(tcp, grasp, shift, shift_x, params):
    """The approach funnel's pull-back (m, FunnelParams): gain times the TCP's distance
    from the grasp's approach axis (moved by the shifts) beyond radius, at most max."""
    gain = params[P_FN_GAIN]
    if gain <= 0.0:
        return 0.0
    d0, d1, d2 = tcp[0, 3] - grasp[0, 3], tcp[1, 3] - grasp[1, 3], tcp[2, 3] - grasp[2, 3]
    across = d0 * grasp[0, 0] + d1 * grasp[1, 0] + d2 * grasp[2, 0] - shift_x
    along = d0 * grasp[0, 1] + d1 * grasp[1, 1] + d2 * grasp[2, 1] - shift
    off_axis = math.sqrt(across * across + along * along) - params[P_FN_RADIUS]
    if off_axis <= 0.0:
        return 0.0
    return min(gain * off_axis, params[P_FN_MAX])


@kernel(*DEPENDS)
def vmc_tick(tcp, jac, gravity, q, dq, width, has_target, tracking, alpha, shift,
             shift_x, add_gravity, params, jd_tau_max, jl_lower, jl_upper, js_max, link_offsets,
             fixed_tips, repulsors, grasp, target_lever, target_velocity, centres,
             hand, scratch, out):
    """One tick into `out` (laid out as shared.components.tick_layout). Arrays: tcp (4, 4) TCP
    pose, jac (6, >=7) its base-aligned Jacobian (linear rows first), gravity (>=7,) torques
    (Nm), q (7,) rad, dq (7,) rad/s; width (m); alpha, shift, shift_x (m, as offset_grasp's;
    the target points sit the approach funnel's pull-back farther back, `_funnel`); params
    (N_PARAMS,); jd_tau_max, jl_lower, jl_upper, js_max (7,; js_max: the speeds above which
    the joint-speed brake acts, rad/s); link_offsets (3, 3) and fixed_tips (m, 3) in the TCP
    frame; repulsors (n_rep, 4) rows (k_r, sigma, pushes the pads (1.0 or 0.0), fades with
    alpha (1.0 or 0.0)); the prepared target: grasp (4, 4) in the finger order used,
    target_lever (3, 3) = grasp-rotated link offsets, target_velocity (3, 3) of the target
    points while tracked, centres (n_rep, 3), hand (6,) the palm's position and the grasp
    point's velocity (zero while not tracked); scratch (24,) working space."""
    n_rep = repulsors.shape[0]
    n_fixed = fixed_tips.shape[0]
    n_pads = 2  # the finger pads, then the fixed points (a sphere's row: pads or not)
    n_tips = n_pads + n_fixed
    rf0 = FIXED
    rc0 = rf0 + 3 * n_rep
    tp0 = rc0 + 3 * n_rep
    for i in range(out.shape[0]):
        out[i] = 0.0
    for a in range(4):
        for b in range(4):
            out[O_TCP + 4 * a + b] = tcp[a, b]
    wrench, lever, offset = scratch[0:6], scratch[6:9], scratch[9:12]
    p, g, force = scratch[12:15], scratch[15:18], scratch[18:21]
    pull = scratch[21:24]  # the pair springs' summed force
    for c in range(6):
        wrench[c] = 0.0
    for a in range(3):
        pull[a] = 0.0

    # The TCP twist (v, w), base-aligned.
    v0 = v1 = v2 = w0 = w1 = w2 = 0.0
    for j in range(7):
        v0 += jac[0, j] * dq[j]
        v1 += jac[1, j] * dq[j]
        v2 += jac[2, j] * dq[j]
        w0 += jac[3, j] * dq[j]
        w1 += jac[4, j] * dq[j]
        w2 += jac[5, j] * dq[j]

    energy = 0.0
    # The target points' offset toward the gripper base: alpha and the funnel's
    # pull-back (the repulsors fade with alpha alone).
    offset_back = alpha
    if has_target:
        out[O_FUNNEL] = _funnel(tcp, grasp, shift, shift_x, params)
        offset_back += out[O_FUNNEL]
    # --- the three gripper-target pairs: two saturated springs and a damper each -------
    for i in range(3):
        _rotate(tcp, link_offsets[i], lever)
        for a in range(3):
            out[O_GRIPPER + 3 * i + a] = tcp[a, 3] + lever[a]
        if has_target:
            for a in range(3):
                out[O_TARGET + 3 * i + a] = (grasp[a, 3] - offset_back * grasp[a, 2]
                                       + shift * grasp[a, 1] + shift_x * grasp[a, 0]
                                       + target_lever[i, a])
                p[a] = out[O_TARGET + 3 * i + a] - out[O_GRIPPER + 3 * i + a]
            r = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
            out[O_PAIR + i] = r
            s_main = spring_scale(params[P_K_MAIN], params[P_F_MAIN], r)
            s_snap = spring_scale(params[P_K_SNAP], params[P_F_SNAP], r)
            energy += spring_energy(params[P_K_MAIN], params[P_F_MAIN], r)
            energy += spring_energy(params[P_K_SNAP], params[P_F_SNAP], r)
            c = damper_coefficient(params[P_C1], params[P_C2], params[P_BETA], r)
            # The gripper point's velocity: v + w x lever.
            g[0] = v0 + (w1 * lever[2] - w2 * lever[1])
            g[1] = v1 + (w2 * lever[0] - w0 * lever[2])
            g[2] = v2 + (w0 * lever[1] - w1 * lever[0])
            for a in range(3):
                v_target = target_velocity[i, a] if tracking else 0.0
                damp = (v_target - g[a]) * c
                if not tracking:  # tracking lost: hold the last target, and damp harder
                    damp -= params[P_LOST] * g[a]
                out[O_MAIN + 3 * i + a] = p[a] * s_main
                out[O_SNAP + 3 * i + a] = p[a] * s_snap
                out[O_DAMPER + 3 * i + a] = damp
                force[a] = p[a] * s_main + p[a] * s_snap + damp
                pull[a] += p[a] * (s_main + s_snap)
            _add_wrench(wrench, lever, force[0], force[1], force[2])
        else:
            for a in range(3):
                out[O_TARGET + 3 * i + a] = out[O_GRIPPER + 3 * i + a]

    # --- near the hand: relative speed above the bound is braked at the TCP ----------
    if has_target and params[P_NH_ON] > 0.0:
        _near_hand(tcp, hand, v0, v1, v2, pull, params, wrench, out)

    # --- the repelled points (finger pads, then fixed points) and the spheres ---------
    for t in range(n_tips):
        if t < n_pads:
            offset[0], offset[1], offset[2] = 0.0, (0.5 if t == 0 else -0.5) * width, 0.0
        else:
            for a in range(3):
                offset[a] = fixed_tips[t - n_pads, a]
        _rotate(tcp, offset, lever)
        for a in range(3):
            out[tp0 + 3 * t + a] = tcp[a, 3] + lever[a]
    if has_target:
        fade = 1.0
        if params[P_FADE_ALPHA] > 0.0:
            fade = min(max(alpha / params[P_FADE_ALPHA], 0.0), 1.0)
        for j in range(n_rep):
            k, sigma = repulsors[j, 0], repulsors[j, 1]
            first = 0 if repulsors[j, 2] > 0.0 else n_pads
            scale = fade if repulsors[j, 3] > 0.0 else 1.0
            for a in range(3):
                out[rc0 + 3 * j + a] = centres[j, a]
            for t in range(first, n_tips):
                dx = out[tp0 + 3 * t] - centres[j, 0]
                dy = out[tp0 + 3 * t + 1] - centres[j, 1]
                dz = out[tp0 + 3 * t + 2] - centres[j, 2]
                r_sq = dx * dx + dy * dy + dz * dz
                gain = scale * repulsor_gain(k, sigma, r_sq)
                energy += scale * repulsor_energy(k, sigma, r_sq)
                out[rf0 + 3 * j] += gain * dx
                out[rf0 + 3 * j + 1] += gain * dy
                out[rf0 + 3 * j + 2] += gain * dz
                for a in range(3):
                    lever[a] = out[tp0 + 3 * t + a] - tcp[a, 3]
                _add_wrench(wrench, lever, gain * dx, gain * dy, gain * dz)

    # --- joint space: tau = J^T wrench, damping, limit springs, gravity ----------------
    limit_max = 0.0
    for j in range(7):
        tau_vmc = 0.0
        for c in range(6):
            tau_vmc += jac[c, j] * wrench[c]
        damping = joint_damper_torque(jd_tau_max[j], params[P_JD_WIDTH], dq[j])
        brake = joint_speed_brake(params[P_JS_DAMPING], js_max[j], dq[j])
        damping += brake
        excess = limit_excess(jl_lower[j], jl_upper[j], q[j])
        limit = -params[P_JL_STIFFNESS] * excess
        energy += 0.5 * params[P_JL_STIFFNESS] * excess * excess
        limit_max = max(limit_max, abs(limit))
        tau = tau_vmc + damping + limit
        if add_gravity:
            tau += gravity[j]
        out[O_TAU + j] = tau
        out[O_GRAVITY + j] = gravity[j]
        out[O_DAMPING + j] = damping
        out[O_SPEED_BRAKE + j] = brake
        out[O_LIMIT + j] = limit
    out[O_ENERGY] = energy
    out[O_LIMIT_MAX] = limit_max


@kernel(*DEPENDS)
def near_hand_bound(d, f_pull, params):
    """The TCP's speed bound relative to the hand (m/s) at distance d (m) from it, with
    the pair springs pulling with f_pull (N); inf beyond `far` (no bound). It is 0, a
    standstill, where the pull alone would put the whole energy bound into the hand.

    Two bounds, each rising linearly from `near` to `far`: the speed, and the energy the
    arm could put into a hand it struck (ISO/TS 15066's power and force limiting): its
    kinetic energy 1/2 mu v^2 (mu: the reduced mass of the arm's effective mass and the
    hand's) plus what the springs' pull stores in the hand's tissue as it presses on,
    F^2 / 2 k_hand."""
    if d >= params[P_NH_FAR]:
        return math.inf
    u = min(max((d - params[P_NH_NEAR]) / (params[P_NH_FAR] - params[P_NH_NEAR]), 0.0), 1.0)
    v_speed = params[P_NH_SPEED] + u * (params[P_NH_FAR_SPEED] - params[P_NH_SPEED])
    e_bound = params[P_NH_ENERGY] + u * (params[P_NH_FAR_ENERGY] - params[P_NH_ENERGY])
    m_r, m_h = params[P_NH_MASS], params[P_NH_HAND_MASS]
    mu = m_r * m_h / (m_r + m_h)
    e_kinetic = max(e_bound - f_pull * f_pull / (2.0 * params[P_NH_HAND_K]), 0.0)
    return min(v_speed, math.sqrt(2.0 * e_kinetic / mu))


@kernel(*DEPENDS)
def _near_hand(tcp, hand, v0, v1, v2, pull, params, wrench, out):
    """The near-hand damper: a force at the TCP against its own velocity and against the
    speed at which it closes on the hand (its velocity relative to the hand's, toward
    the palm), by how much each passes the bound (one-sided: none below it). Closing
    speed, not all relative speed: a hand moving away must not drag the arm after it.
    And its own speed too: the hand's velocity comes from the headset, 40 ms and a filter
    late, so a hand that has just stopped still looks as if it moved away."""
    dx, dy, dz = hand[0] - tcp[0, 3], hand[1] - tcp[1, 3], hand[2] - tcp[2, 3]
    r = math.sqrt(dx * dx + dy * dy + dz * dz)
    d = max(r - params[P_NH_RADIUS], 0.0)
    f_pull = math.sqrt(pull[0] * pull[0] + pull[1] * pull[1] + pull[2] * pull[2])
    bound = near_hand_bound(d, f_pull, params)
    out[O_HAND_DISTANCE] = d
    if bound == math.inf:  # the buffer goes out in the diagnostics: finite, -1 for none
        out[O_SPEED_BOUND] = NO_BOUND
        return
    out[O_SPEED_BOUND] = bound
    damping = params[P_NH_DAMPING]
    _one_sided(v0, v1, v2, bound, damping, wrench, out)
    if r > EPS_M:
        nx, ny, nz = dx / r, dy / r, dz / r
        closing = (v0 - hand[3]) * nx + (v1 - hand[4]) * ny + (v2 - hand[5]) * nz
        if closing > bound:
            f = -damping * (closing - bound)
            _push_tcp(f * nx, f * ny, f * nz, wrench, out)


@kernel(*DEPENDS)
def _one_sided(vx, vy, vz, bound, damping, wrench, out):
    """Adds -damping (|v| - bound) v / |v| at the TCP when |v| > bound."""
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    if speed <= bound:
        return
    gain = -damping * (speed - bound) / speed
    _push_tcp(gain * vx, gain * vy, gain * vz, wrench, out)


@kernel(*DEPENDS)
def _push_tcp(fx, fy, fz, wrench, out):
    """The near-hand damper's force F at the TCP: into the wrench and its output."""
    out[O_NEAR_HAND] += fx
    out[O_NEAR_HAND + 1] += fy
    out[O_NEAR_HAND + 2] += fz
    wrench[0] += fx
    wrench[1] += fy
    wrench[2] += fz


@kernel(*DEPENDS)
def _add_wrench(wrench, lever, fx, fy, fz):
    """Adds force F at lever r to the wrench (sum F, sum r x F)."""
    wrench[0] += fx
    wrench[1] += fy
    wrench[2] += fz
    wrench[3] += lever[1] * fz - lever[2] * fy
    wrench[4] += lever[2] * fx - lever[0] * fz
    wrench[5] += lever[0] * fy - lever[1] * fx
