"""One simulated handover, with every core in one process (no transport).

The simulated person holds a catalog object and moves as a motion script says; the
simulated headset reports the hand over the real wire protocol (encoded and decoded
every frame); the bridge core turns it into the grasp target; the gripper module, the VMC
controller and the torque limiter run as in their services; MuJoCo steps at 1 kHz; the
HandoverSim judge decides. The services over Zenoh run the same cores; this path exists
so that many trials can run fast (the benchmark) and so that a handover can be studied
tick by tick.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass

import numpy as np

from services.controller.core import Target, TickInput, TorqueLimiter, VmcController
from services.gripper.core import GripperModule, Observation, Phase
from services.headset_bridge.core import BridgeCore
from services.simbot.human import MOTION_KINDS
from services.simbot.person import SimulatedPerson
from shared.headset import decode_hand
from shared.metrics import table_one
from shared.params import SimbotParams, load_profile, parse_override
from shared.robot import virtual_link_points

TICK_S = 0.001


@dataclass(frozen=True)
class EpisodeResult:
    object: str
    motion: str
    seed: int
    success: bool
    failure: str | None
    t_a_s: float | None
    e_d_cm: float | None
    e_theta_deg: float | None
    duration_s: float
    transitions: list
    metrics: dict | None = None  # Table I (shared.metrics), up to the fingers' closing


def run_episode(object_name: str, motion: str, seed: int, profile_name: str = "authoritative",
                overrides: dict | None = None) -> EpisodeResult:
    profile = load_profile(profile_name, overrides)
    person = SimulatedPerson.build(SimbotParams(), object_name, motion, seed)
    sim = person.robot
    bridge = BridgeCore(person.object)
    controller, limiter = VmcController(profile.controller), TorqueLimiter()
    module = GripperModule(profile.gripper, profile.controller.alpha)
    target = out_bridge = distances = None
    alpha = profile.controller.alpha
    links = (profile.controller.link_length, profile.controller.base_offset)
    times, grip_points, target_points = [], [], []  # Table I's record, from the first target
    transitions = []
    outcome = None
    for k in range(int(person.judge.params.timeout_s / TICK_S) + 1):
        t = k * TICK_S
        for datagram in person.before_step(t):
            out_bridge = bridge.on_frame(decode_hand(datagram)) or out_bridge
        out_bridge = bridge.check(t) or out_bridge
        if out_bridge is not None:
            target = Target(out_bridge.grasp, out_bridge.grasp_twist, out_bridge.palm[:3, 3],
                            out_bridge.palm[:3, :3])
        tracking = out_bridge is not None and out_bridge.tracking
        hand = sim.hand
        decision = module.step(Observation(
            t=t, hand_speed=float(np.linalg.norm(out_bridge.hand_velocity)) if tracking
            else None, pair_distances=distances, gripper_width=sim.width,
            gripper_grasped=hand.grasped, gripper_idle=hand.target.action == "idle",
            gripper_seq=hand.target.seq))
        alpha = decision.alpha
        if decision.command is not None:
            c = decision.command
            sim.gripper(c.action, c.width, c.speed, c.force, c.epsilon_inner,
                        c.epsilon_outer, module.command_seq)
        if decision.transition is not None:
            tr = decision.transition
            transitions.append((round(tr.t, 3), tr.target.value, tr.reason))
            if tr.target in (Phase.ACTIVE, Phase.CLOSING):
                person.notify(f"gripper_{tr.target.value}", t)
        inp = TickInput(sim.q, sim.dq, sim.width, target, tracking, alpha, True)
        out = controller.step(inp)
        if target is not None:
            times.append(t)
            grip_points.append(out.gripper_points)
            target_points.append(virtual_link_points(target.grasp, *links))
        if limiter.previous is None:
            limiter.reset(out.gravity)
        tau, _ = limiter.limit(out.tau_request)
        distances = np.linalg.norm(out.target_points - out.gripper_points, axis=1) \
            if target is not None else None
        sim.step(tau)
        outcome = person.after_step(t)
        if outcome.done:
            break
    # Table I's trial ends when the fingers close on the object (the judge's t_a).
    close_index = int(np.searchsorted(times, outcome.t_a)) \
        if outcome.success and outcome.t_a is not None else None
    metrics = table_one(np.array(times), np.array(grip_points), np.array(target_points),
                        close_index, t_start=0.0) if times else None
    return EpisodeResult(
        object=object_name, motion=motion, seed=seed, success=outcome.success,
        failure=outcome.failure, t_a_s=outcome.t_a,
        e_d_cm=metrics.e_d if metrics else None,
        e_theta_deg=metrics.e_theta if metrics else None, duration_s=outcome.t,
        transitions=transitions, metrics=asdict(metrics) if metrics else None)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="handover episode", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--object", default="cardboard_box")
    p.add_argument("--motion", default="still", choices=MOTION_KINDS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--profile", default="authoritative")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    r = run_episode(args.object, args.motion, args.seed, args.profile,
                    dict(parse_override(s) for s in args.set))
    if args.json:
        print(json.dumps(asdict(r)))
    else:
        verdict = "success" if r.success else f"failure ({r.failure})"
        print(f"{r.object}, {r.motion}, seed {r.seed}: {verdict} after {r.duration_s:.2f} s")
        for t, phase, reason in r.transitions:
            print(f"  t={t:6.3f} s  -> {phase:9s} {reason}")
        if r.t_a_s is not None:
            print(f"  t_a {r.t_a_s:.2f} s, e_d {r.e_d_cm:.2f} cm, e_theta {r.e_theta_deg:.1f} deg")
    return 0 if r.success else 1


if __name__ == "__main__":
    sys.exit(main())
