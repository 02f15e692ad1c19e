"""One simulated handover, with every core in one process (no transport).

The simulated person holds a catalog object and moves as a motion script says; the
simulated headset reports the hand over the real wire protocol (encoded and decoded
every frame); the bridge core turns it into the grasp target; the gripper module, the VMC
controller and the torque limiter run as in their services; MuJoCo steps at 1 kHz; the
HandoverSim judge decides. The re-planning baseline (services.replan) can take the
controller's and the gripper module's place, on the same seeds. The services over Zenoh
run the same cores; this path exists so that many trials can run fast (the benchmark) and
so that a handover can be studied tick by tick.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass

import numpy as np

from services.controller.core import Target, TickInput, TorqueLimiter, VmcController
from services.gripper.core import GripperModule, Observation, Phase
from services.headset_bridge.core import BridgeCore
from services.replan.core import ReplanController, Stage
from services.simbot.human import MOTION_KINDS
from services.simbot.person import BringParams, SimulatedPerson
from shared.headset import decode_hand
from shared.metrics import table_one
from shared.params import Profile, SimbotParams, load_profile, parse_override
from shared.robot import virtual_link_offsets, virtual_link_points

TICK_S = 0.001
CONTROLLERS = ("vmc", "replan")
TRACE_EVERY = 10  # ticks between the samples of a recorded trace (100 Hz)
_NO_GRAVITY = np.zeros(7)  # the baseline's torque request includes gravity
_NO_GRAVITY.flags.writeable = False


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
    controller: str = "vmc"
    profile: str = "authoritative"
    start_q: tuple[float, ...] = ()
    brought_at: float | None = None  # when a cooperative person brought the object
    trace: dict | None = None  # t, right finger point and its target (m), at 100 Hz


class _VmcArm:
    """The VMC interaction layer and the Gripper Control Module, as their services run
    them."""

    def __init__(self, profile: Profile, sim, person: SimulatedPerson) -> None:
        self.sim, self.person = sim, person
        self.controller = VmcController(profile.controller)
        self.module = GripperModule(profile.gripper, profile.controller.alpha)
        self.distances = None
        self.limit_torque = 0.0
        self.transitions: list = []

    def step(self, t: float, target: Target | None, hand_speed: float | None,
             tracking: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """(torque request, gravity, gripper points (3, 3), the grasp pose it heads to)
        for this tick."""
        sim, hand = self.sim, self.sim.hand
        decision = self.module.step(Observation(
            t=t, hand_speed=hand_speed, pair_distances=self.distances,
            gripper_width=sim.width, gripper_grasped=hand.grasped,
            gripper_idle=hand.target.action == "idle", gripper_seq=hand.target.seq,
            joint_limit_torque=self.limit_torque))
        if decision.command is not None:
            c = decision.command
            sim.gripper(c.action, c.width, c.speed, c.force, c.epsilon_inner,
                        c.epsilon_outer, self.module.command_seq)
        if decision.transition is not None:
            tr = decision.transition
            self.transitions.append((round(tr.t, 3), tr.target.value, tr.reason))
            if tr.target in (Phase.ACTIVE, Phase.CLOSING):
                self.person.notify(f"gripper_{tr.target.value}", t)
        out = self.controller.step(TickInput(sim.q, sim.dq, sim.width, target, tracking,
                                             decision.alpha, True, decision.shift))
        self.distances = out.pair_distances if target is not None else None
        if out.joint_limit is self.controller.joint_limit.zero_torque:
            self.limit_torque = 0.0  # every joint clear of its limits: most ticks
        else:
            jl = out.joint_limit.tolist()
            self.limit_torque = max(max(jl), -min(jl))
        return out.tau_request, out.gravity, out.gripper_points, out.grasp


class _ReplanArm:
    """The re-planning baseline: it commands the gripper itself (services.replan.core)."""

    def __init__(self, profile: Profile, sim, person: SimulatedPerson) -> None:
        self.sim, self.person = sim, person
        self.core = ReplanController(profile.replan)
        self.grip = profile.gripper
        self.links = virtual_link_offsets(profile.controller.link_length,
                                          profile.controller.base_offset)
        self.stage = self.core.stage
        self.seq = 0
        self.transitions: list = []
        self._heading: tuple = (None, None, None)  # (target grasp, swapped, grasp used)

    def step(self, t: float, target: Target | None, hand_speed: float | None,
             tracking: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        sim, hand = self.sim, self.sim.hand
        out = self.core.step(t, sim.q, sim.dq, sim.width,
                             None if target is None else target.grasp, hand.grasped,
                             hand.target.action == "idle")
        if out.gripper is not None:
            self.seq += 1
            g = self.grip
            if out.gripper == "grasp":  # the same grasp command as the gripper module's
                width = 0.5 * (g.min_object_width + g.open_width)
                sim.gripper("grasp", width, g.grasp_speed, g.grasp_force,
                            width - g.min_object_width, g.open_width - width, self.seq)
            else:
                sim.gripper("move", g.open_width, g.open_speed, 0.0, 0.0, 0.0, self.seq)
        if out.stage is not self.stage:
            self.transitions.append((round(t, 3), out.stage.value,
                                     f"re-planned at t = {t:.2f} s"))
            if out.stage is Stage.APPROACH:  # its final approach: what "active" is to VMC
                self.person.notify("gripper_active", t)
            elif out.stage is Stage.CLOSING:
                self.person.notify("gripper_closing", t)
            self.stage = out.stage
        tcp = out.tcp
        gripper_points = tcp[:3, 3] + self.links @ tcp[:3, :3].T
        return out.tau_request, _NO_GRAVITY, gripper_points, self._grasp_used(target)

    def _grasp_used(self, target: Target | None) -> np.ndarray | None:
        """The target's grasp in the planner's finger order, made once per target."""
        if target is None:
            return None
        grasp, swapped, used = self._heading
        if grasp is not target.grasp or swapped != self.core.swapped:
            used = self.core.oriented(target.grasp)
            self._heading = (target.grasp, self.core.swapped, used)
        return used


def run_episode(object_name: str, motion: str, seed: int, profile_name: str = "authoritative",
                overrides: dict | None = None, *, controller: str = "vmc",
                start_q: np.ndarray | None = None, bring: BringParams | None = None,
                trace: bool = False) -> EpisodeResult:
    """One handover of `object_name` moved as `motion` (drawn from `seed`), by the VMC
    controller ("vmc") or the re-planning baseline ("replan"), from the robot pose
    `start_q` (default: SimbotParams.start_q), with a cooperative person if `bring`."""
    if controller not in CONTROLLERS:
        raise ValueError(f"controller {controller!r}: one of {CONTROLLERS}")
    profile = load_profile(profile_name, overrides)
    params = SimbotParams() if start_q is None else \
        SimbotParams(start_q=tuple(float(v) for v in start_q))
    person = SimulatedPerson.build(params, object_name, motion, seed, bring=bring)
    sim = person.robot
    bridge = BridgeCore(person.object)
    arm = (_VmcArm if controller == "vmc" else _ReplanArm)(profile, sim, person)
    limiter = TorqueLimiter()
    target = out_bridge = None
    links = (profile.controller.link_length, profile.controller.base_offset)
    times, grip_points, target_points = [], [], []  # Table I's record, from the first target
    target_now = hand_speed = heading = None
    tracking = False
    outcome = None
    for k in range(int(person.judge.params.timeout_s / TICK_S) + 1):
        t = k * TICK_S
        fresh = False
        for datagram in person.before_step(t):
            out_bridge = bridge.on_frame(decode_hand(datagram)) or out_bridge
            fresh = True
        lost = bridge.check(t)
        if lost is not None:
            out_bridge, fresh = lost, True
        if fresh and out_bridge is not None:
            # The target changes at the headset's rate, not at 1 kHz: so do these.
            target = Target(out_bridge.grasp, out_bridge.grasp_twist, out_bridge.palm[:3, 3],
                            out_bridge.palm[:3, :3])
            tracking = out_bridge.tracking
            v = out_bridge.hand_velocity
            hand_speed = math.sqrt(float(v @ v)) if tracking else None
        tau_request, gravity, gripper_points, grasp = arm.step(t, target, hand_speed,
                                                               tracking)
        if grasp is not None and grasp is not heading:
            # Table I's target points: the grasp the arm heads to, in the finger order it
            # chose (symmetric_grasp); a new array only when the target changes.
            heading, target_now = grasp, virtual_link_points(grasp, *links)
        if target is not None:
            times.append(t)
            grip_points.append(gripper_points)
            target_points.append(target_now)
        if limiter.previous is None:
            limiter.reset(gravity if controller == "vmc" else tau_request)
        tau, _ = limiter.limit(tau_request)
        sim.step(tau)
        outcome = person.after_step(t)
        if outcome.done:
            break
    # Table I's trial ends when the fingers close on the object (the judge's t_a).
    close_index = int(np.searchsorted(times, outcome.t_a)) \
        if outcome.success and outcome.t_a is not None else None
    g, o = np.array(grip_points), np.array(target_points)
    metrics = table_one(np.array(times), g, o, close_index, t_start=0.0) if times else None
    recorded = None
    if trace and times:
        recorded = {"t": times[::TRACE_EVERY], "finger": g[::TRACE_EVERY, 1].tolist(),
                    "target": o[::TRACE_EVERY, 1].tolist(),
                    "t_a": outcome.t_a if outcome.success else None}
    return EpisodeResult(
        object=object_name, motion=motion, seed=seed, success=outcome.success,
        failure=outcome.failure, t_a_s=outcome.t_a,
        e_d_cm=metrics.e_d if metrics else None,
        e_theta_deg=metrics.e_theta if metrics else None, duration_s=outcome.t,
        transitions=arm.transitions, metrics=asdict(metrics) if metrics else None,
        controller=controller, profile=profile.name, start_q=tuple(params.start_q),
        brought_at=person.brought_at, trace=recorded)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="handover episode", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--object", default="cardboard_box")
    p.add_argument("--motion", default="still", choices=MOTION_KINDS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--profile", default="authoritative")
    p.add_argument("--controller", default="vmc", choices=CONTROLLERS)
    p.add_argument("--cooperative", action="store_true",
                   help="a person who brings the object toward the approaching gripper")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    r = run_episode(args.object, args.motion, args.seed, args.profile,
                    dict(parse_override(s) for s in args.set), controller=args.controller,
                    bring=BringParams() if args.cooperative else None)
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
