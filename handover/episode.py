"""One simulated handover, in one process: the lockstep cell's own nodes on a LocalBus.

The nodes are the services' own objects: simbot (services.simbot.node: the simulated
person holding a catalog object and moving as a motion script says, its headset, MuJoCo
at 1 kHz and the HandoverSim judge), the controller (services.controller.service: the
stack, its compiled tick and torque limiter) and the gripper module
(services.gripper.service), exchanging the services' messages on an in-process bus
(shared.bus.local: objects, no encoding, in a fixed order). The headset's datagrams are
the real wire protocol, encoded and decoded every frame; the bridge's core
(services.headset_bridge.core) answers each state with the HandTarget the bridge service
builds. The re-planning baseline (services.replan) can take the controller's and the
gripper module's place, on the same seeds.

A tick runs in the order the lockstep services answer a joint state over Zenoh, so a
lockstep run of the services and this episode give the same handover
(tests/test_episode_matches_services.py). At the joint state of tick k:
- the bridge has the datagrams the headset sent before the steps of ticks < k, and
  answers with a hand target stamped t_k;
- the controller and the gripper module use the hand target, the module's alpha and the
  controller's status stamped t_(k-1) (they synchronise on the previous state:
  shared.sync);
- the module's gripper command and its report (which the person reacts to) reach simbot
  for the step of tick k+1 (as with `--wait-for gripper`);
- simbot reports the hand's state with every 10th joint state (100 Hz).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np

from services.controller.core import TorqueLimiter
from services.controller.service import SYNC_CHOICES, ControllerService
from services.controller.stack import ControlStack
from services.gripper.service import GripperService
from services.headset_bridge.core import BridgeCore, BridgeOutput, TargetMessages
from services.replan.core import ReplanController, Stage
from services.simbot.human import MOTION_KINDS
from services.simbot.node import SimbotService
from services.simbot.person import BringParams, SimulatedPerson
from services.simbot.safety import FAR_M, SafetyMeter
from shared import messages as m
from shared.bus import publisher
from shared.bus.local import LocalBus
from shared.geometry import pose_to_matrix
from shared.grasp import virtual_link_offsets, virtual_link_points
from shared.headset import decode_hand
from shared.kinematics import FrankaKinematics
from shared.metrics import table_one
from shared.params import Profile, SimbotParams, load_profile, parse_override
from shared.robot import add_robot_argument
from shared.topics import Topics

TICK_S = 0.001
CONTROLLERS = ("vmc", "replan")
TRACE_EVERY = 10  # ticks between the samples of a recorded trace (100 Hz)
CELL_PREFIX = "episode"  # the in-process cell's topics (no Zenoh: nothing else hears them)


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
    # How the arm came to the hand (services.simbot.safety): peak speeds, energy near the
    # hand, clearance, the reflex that stopped it.
    safety: dict | None = None
    failure_reason: str | None = None


class PartClock:
    """Where an episode's time goes: `lap(part)` adds the time since the previous lap to
    `part` (perf_counter seconds). scripts/bench_episode.py passes one; an episode run
    without it laps on `NO_CLOCK`, which does nothing."""

    PARTS = ("setup", "bridge", "controller", "gripper module",
             "simbot: person, headset, physics", "safety", "simbot: judge, state", "record")

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(self.PARTS, 0.0)
        self._last = time.perf_counter()

    def start(self) -> None:
        self._last = time.perf_counter()

    def lap(self, part: str) -> None:
        now = time.perf_counter()
        self.seconds[part] += now - self._last
        self._last = now


class _NoClock:
    def start(self) -> None:
        return None

    def lap(self, part: str) -> None:
        return None


NO_CLOCK = _NoClock()


class _Bridge:
    """The headset bridge in lockstep, in process: at the state of tick k, the datagrams
    the headset sent before it, each received at t_k, then the tracking check, then the
    HandTarget stamped t_k on the cell's bus, as the bridge service answers each tick."""

    def __init__(self, person: SimulatedPerson, bus: LocalBus, topics: Topics) -> None:
        self.core = BridgeCore(person.object)
        self.object_name = person.object.name
        self.queued: list[bytes] = []  # simbot's headset sink
        self.last: BridgeOutput | None = None
        self.targets = TargetMessages()
        self.pub = publisher(bus, topics, "hand_target")

    def answer(self, t: float) -> m.HandTarget:
        for datagram in self.queued:
            out = self.core.on_frame(decode_hand(datagram), t)
            if out is not None:
                self.last = out
        self.queued.clear()
        lost = self.core.check(t)
        if lost is not None:
            self.last = lost
        target = self.targets.make(self.last, t, self.object_name)
        self.pub.put(target)
        return target


class _VmcArm:
    """The controller and the Gripper Control Module: their service nodes, in lockstep on
    the cell's bus, answering simbot's joint state with a torque (and alpha, the status,
    the module's commands and report)."""

    def __init__(self, profile: Profile, cell: _Cell) -> None:
        self.simbot = cell.simbot
        self.controller = ControllerService(cell.bus, cell.topics, profile.controller,
                                            "lockstep", sync=SYNC_CHOICES,
                                            robot=cell.simbot.robot.robot)
        self.gripper = GripperService(cell.bus, cell.topics, profile, "lockstep")
        self.transitions: list = []  # (t, phase, reason), the module's, in order

    @property
    def stack(self) -> ControlStack:
        return self.controller.stack


    def step(self, state: m.JointState, target: m.HandTarget, clock=NO_CLOCK):
        """(torque, gripper points (3, 3), the grasp pose it heads to) for `state`."""
        if not self.controller.poll_once():
            raise RuntimeError(f"the controller did not answer the state of t={state.stamp}")
        clock.lap("controller")
        if not self.gripper.poll_once():
            raise RuntimeError(f"the gripper module did not answer the state of "
                               f"t={state.stamp}")
        tr = self.gripper.last_decision.transition
        if tr is not None:
            self.transitions.append((round(tr.t, 3), tr.target.value, tr.reason))
        clock.lap("gripper module")
        command, out = self.simbot.take_commands(), self.controller.last_tick.out
        return command.tau, out.gripper_points, out.grasp


class _ReplanArm:
    """The re-planning baseline: it commands the gripper itself (services.replan.core),
    from the same hand targets the controller would see."""

    def __init__(self, profile: Profile, cell: _Cell) -> None:
        sim = self.sim = cell.simbot.robot
        self.person = cell.simbot.person
        self.core = ReplanController(profile.replan, FrankaKinematics(sim.robot),
                                     sim.robot.limits)
        self.grip = profile.gripper
        # The gripper module's pre-shape (preshape_margin), for the same object.
        self.open_to = self.grip.preshape_width(self.person.object.grasp_width)
        self.links = virtual_link_offsets(profile.controller.link_length,
                                          profile.controller.base_offset)
        self.stage = self.core.stage
        self.seq = 0
        self.transitions: list = []
        self.previous_target: m.HandTarget | None = None
        self._grasp: tuple = (None, None)  # (the pose's bytes, its 4x4 grasp)
        self._heading: tuple = (None, None, 0.0, None)  # (target grasp, swapped, tilt, used)
        self.limiter: TorqueLimiter | None = None

    def _target_grasp(self) -> np.ndarray | None:
        """The grasp of the last tracked target (None before the first)."""
        msg = self.previous_target
        if msg is not None and msg.tracking:
            key = msg.grasp_pose.tobytes()
            if key != self._grasp[0]:
                self._grasp = (key, pose_to_matrix(msg.grasp_pose))
        return self._grasp[1]

    def step(self, state: m.JointState, target: m.HandTarget, clock=NO_CLOCK):
        t, sim, hand = state.stamp, self.sim, self.sim.hand
        grasp = self._target_grasp()
        msg = self.previous_target
        tilt_limit = msg.grasp_tilt if msg is not None and msg.tracking else 0.0
        out = self.core.step(t, state.q, state.dq, sim.width, grasp, hand.grasped,
                             hand.target.action == "idle", tilt_limit)
        if out.gripper is not None:
            self.seq += 1
            g = self.grip
            if out.gripper == "grasp":  # the same grasp command as the gripper module's
                width, inner, outer = g.grasp_band(msg.grasp_width if msg is not None
                                                   and msg.grasp_width > 0.0
                                                   else self.person.object.grasp_width)
                sim.gripper("grasp", width, g.grasp_speed, g.grasp_force, inner, outer,
                            self.seq)
            else:
                sim.gripper("move", self.open_to, g.open_speed, 0.0, 0.0, 0.0, self.seq)
        elif self.seq == 0 and sim.width > self.open_to + 0.001:  # the pre-shape, at once
            self.seq += 1
            sim.gripper("move", self.open_to, self.grip.open_speed, 0.0, 0.0, 0.0, self.seq)
        if out.stage is not self.stage:
            self.transitions.append((round(t, 3), out.stage.value,
                                     f"re-planned at t = {t:.2f} s"))
            if out.stage is Stage.APPROACH:  # its final approach: what "active" is to VMC
                self.person.notify("gripper_active", t)
            elif out.stage is Stage.CLOSING:
                self.person.notify("gripper_closing", t)
            self.stage = out.stage
        if self.limiter is None:  # its first torque is what it asks for: no jump
            self.limiter = TorqueLimiter()
            self.limiter.reset(out.tau_request)
        tau, _ = self.limiter.limit(out.tau_request)
        tcp = out.tcp
        gripper_points = tcp[:3, 3] + self.links @ tcp[:3, :3].T
        self.previous_target = target
        used = self._grasp_used(grasp)
        clock.lap("controller")
        return tau, gripper_points, used

    def _grasp_used(self, grasp: np.ndarray | None) -> np.ndarray | None:
        """The target's grasp in the planner's finger order and tilt, made once per target
        and plan."""
        if grasp is None:
            return None
        seen, swapped, tilt, used = self._heading
        if seen is not grasp or swapped != self.core.swapped or tilt != self.core.tilt:
            used = self.core.oriented(grasp)
            self._heading = (grasp, self.core.swapped, self.core.tilt, used)
        return used


def _simbot_params(start_q, robot: str) -> SimbotParams:
    """simbot's parameters for the arm `robot`, from `start_q` (None: its default)."""
    if start_q is None:
        return SimbotParams(robot=robot)
    return SimbotParams(start_q=tuple(float(v) for v in start_q), robot=robot)


class _Cell:
    """The lockstep cell in one process: simbot (the person, MuJoCo, the judge), the
    bridge and the arm on one LocalBus, ticked in the order the lockstep services answer
    a joint state (see the module docstring)."""

    def __init__(self, profile: Profile, params: SimbotParams, person: SimulatedPerson,
                 controller: str) -> None:
        self.bus, self.topics = LocalBus(), Topics(CELL_PREFIX)
        self.bridge = _Bridge(person, self.bus, self.topics)
        # The module's reports wait for the state after the one they answer, as with
        # `--wait-for gripper` over Zenoh; the baseline has no module to wait for.
        self.simbot = SimbotService(self.bus, self.topics, params, "lockstep",
                                    wait_for=("gripper",) if controller == "vmc" else (),
                                    person=person, headset_sink=self.bridge.queued.append)
        self.arm = (_VmcArm if controller == "vmc" else _ReplanArm)(profile, self)
        self.simbot.start_lockstep()
        # Up to the judge's timeout, and the tick that reaches it.
        self.max_ticks = int(person.judge.params.timeout_s / TICK_S) + 1

    def answer(self, clock=NO_CLOCK) -> tuple[m.JointState, tuple]:
        """The bridge's and the arm's answers to simbot's newest state: (the state,
        (torque, gripper points, the grasp the arm heads to))."""
        state = self.simbot.last_state
        target = self.bridge.answer(state.stamp)
        clock.lap("bridge")
        return state, self.arm.step(state, target, clock)


def run_episode(object_name: str, motion: str, seed: int, profile_name: str = "authoritative",
                overrides: dict | None = None, *, controller: str = "vmc",
                start_q: np.ndarray | None = None, bring: BringParams | None = None,
                trace: bool = False, robot: str = "panda",
                clock: PartClock | _NoClock = NO_CLOCK) -> EpisodeResult:
    """One handover of `object_name` moved as `motion` (drawn from `seed`), by the VMC
    controller ("vmc") or the re-planning baseline ("replan"), from the robot pose
    `start_q` (default: SimbotParams.start_q), with a cooperative person if `bring`, on
    the arm `robot` (panda, fr3). A PartClock `clock` is told where the ticks' time goes.
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"controller {controller!r}: one of {CONTROLLERS}")
    clock.start()
    profile = load_profile(profile_name, overrides)
    params = _simbot_params(start_q, robot)
    person = SimulatedPerson.build(params, object_name, motion, seed, bring=bring)
    sim = person.robot
    cell = _Cell(profile, params, person, controller)
    links = (profile.controller.link_length, profile.controller.base_offset)
    times, grip_points, target_points = [], [], []  # Table I's record, from the first target
    target_now = heading = None
    meter = SafetyMeter(sim, person.scene)

    def measure(t: float) -> None:  # after the physics step, before the person's judge
        clock.lap("simbot: person, headset, physics")
        meter.update(t)
        clock.lap("safety")

    cell.simbot.after_physics = measure
    clock.lap("setup")
    for _ in range(cell.max_ticks):
        state, (tau, gripper_points, grasp) = cell.answer(clock)
        if grasp is not None and grasp is not heading:
            # Table I's target points: the grasp the arm heads to, in the finger order it
            # chose (symmetric_grasp); a new array only when the target changes.
            heading, target_now = grasp, virtual_link_points(grasp, *links)
        if heading is not None:
            times.append(state.stamp)
            grip_points.append(gripper_points)
            target_points.append(target_now)
        clock.lap("record")
        cell.simbot.lockstep_tick(tau)
        clock.lap("simbot: judge, state")
        if person.outcome.done:
            break
    outcome = person.outcome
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
    clock.lap("record")
    safety = meter.figures()
    clock.lap("safety")
    arm = cell.arm
    reason = outcome.reason if outcome.success else _refusal(arm, profile) or outcome.reason
    return EpisodeResult(
        object=object_name, motion=motion, seed=seed, success=outcome.success,
        failure=outcome.failure, t_a_s=outcome.t_a,
        e_d_cm=metrics.e_d if metrics else None,
        e_theta_deg=metrics.e_theta if metrics else None, duration_s=outcome.t,
        transitions=arm.transitions, metrics=asdict(metrics) if metrics else None,
        controller=controller, profile=profile.name, start_q=tuple(params.start_q),
        brought_at=person.brought_at, trace=recorded, safety=safety,
        failure_reason=reason)


def _refusal(arm, profile: Profile) -> str | None:
    """Why a VMC arm never moved, if its controller refused the first target."""
    stack = getattr(arm, "stack", None)
    if stack is None or stack.armed or not stack.refusals:
        return None
    return (f"the controller refused every target: its stored virtual energy stayed above "
            f"max_initial_energy (last {stack.arming_energy:.1f} J > "
            f"{profile.controller.max_initial_energy:.0f} J)")


class FirstTarget(NamedTuple):
    """The controller's inputs on the tick its first tracked hand target reaches it."""

    state: m.JointState
    target: m.HandTarget
    alpha: m.Alpha | None


def first_target(object_name: str, motion: str, seed: int, start_q=None,
                 profile_name: str = "authoritative", robot: str = "panda") -> FirstTarget:
    """What the controller is given on the tick it first sees a tracked hand (where it
    arms, or refuses a target storing more than max_initial_energy), in the trial
    run_episode runs for these arguments. Before that tick the arm only holds itself,
    whatever the springs, so the stack of the profile with other springs can be judged
    on these inputs (handover.tuning.arming)."""
    params = _simbot_params(start_q, robot)
    person = SimulatedPerson.build(params, object_name, motion, seed)
    cell = _Cell(load_profile(profile_name), params, person, "vmc")
    join = cell.arm.controller.join
    for _ in range(cell.max_ticks):
        state, (tau, _, _) = cell.answer()
        target = join.input("hand_target")  # what the stack was given this tick
        if target is not None and target.tracking:
            return FirstTarget(state, target, join.input("alpha"))
        cell.simbot.lockstep_tick(tau)
    raise RuntimeError(f"{object_name} {motion} seed {seed}: the hand was never tracked")


def _clearance(metres: float) -> str:
    # The meter measures clearances up to FAR_M exactly, and caps the rest there.
    return f"{100 * metres:.1f} cm" if metres < FAR_M else f">= {100 * FAR_M:.0f} cm"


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
    add_robot_argument(p)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    r = run_episode(args.object, args.motion, args.seed, args.profile,
                    dict(parse_override(s) for s in args.set), controller=args.controller,
                    bring=BringParams() if args.cooperative else None, robot=args.robot)
    if args.json:
        print(json.dumps(asdict(r)))
    else:
        verdict = "success" if r.success else f"failure ({r.failure}: {r.failure_reason})"
        print(f"{r.object}, {r.motion}, seed {r.seed}: {verdict} after {r.duration_s:.2f} s")
        for t, phase, reason in r.transitions:
            print(f"  t={t:6.3f} s  -> {phase:9s} {reason}")
        if r.e_d_cm is not None:  # Table I's figures exist for a handover that succeeded
            print(f"  t_a {r.t_a_s:.2f} s, e_d {r.e_d_cm:.2f} cm, e_theta {r.e_theta_deg:.1f} deg")
        s = r.safety
        print(f"  peak joint speed {100 * s['peak_dq_ratio']:.0f} % of its limit, TCP "
              f"{s['peak_tcp_speed']:.2f} m/s; near the hand {s['peak_rel_speed_near_hand']:.2f}"
              f" m/s relative, {s['peak_kinetic_energy_near_hand']:.2f} J; closest "
              + _clearance(s['min_hand_clearance']))
    return 0 if r.success else 1


if __name__ == "__main__":
    sys.exit(main())
