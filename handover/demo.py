"""`handover demo`: complete handovers in simulation, every service a process over Zenoh.

For each object: simbot with a simulated person holding it (and a simulated headset that
sends the hand over UDP), the headset bridge, the VMC controller and the gripper module,
all on loopback, in realtime. It waits for HandoverSim's verdict, prints a table (object,
motion, success, t_a, final distance and angle errors) and writes `summary.json` and every
service's log to the output folder. The processes and their flags: configs/cells/demo.toml.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
import uuid
from collections import deque
from pathlib import Path

from handover.bench.plan import bring_for
from handover.cell import Launch, load_cell, plan
from handover.procs import (
    ServiceGroup,
    free_port,
    free_udp_port,
    wait_for_listener,
    wait_until,
)
from services.simbot.human import MOTION_KINDS
from shared import messages as m
from shared.bus import BusConfig, open_session
from shared.catalog import load_catalog
from shared.pairing import preshared_pair
from shared.robot import add_robot_argument

# The 1 kHz pair (simbot, controller) spins in lockstep; the bridge and the gripper module
# sleep between polls, leaving the cores to it (docs/performance.md, lockstep).
WAIT = "sleep"
# Joint states kept with run_handover(joints=True): the verdict comes 0.6 s after t_a
# (HandoverSim's release and hold), and a lockstep run goes on a little after it.
KEPT_STATES = 5000
DEFAULT_PLAN = (("cardboard_box", "translation"), ("banana", "rotation"),
                ("spoon", "translation"), ("plastic_cup", "rotation"))


class Watcher:
    """Collects the verdict and Table I's e_d and e_theta as the fingers close on the
    object (at t_a, as the bench takes them); with `joints`, the robot's last joint
    states too (raw: decoded only when asked for)."""

    def __init__(self, session, topics, joints: bool = False) -> None:
        self.lock = threading.Lock()
        self.outcome: m.HandoverOutcome | None = None
        self.at_grasp: m.GripperModuleState | None = None
        self._phase = ""
        self.states: deque[bytes] = deque(maxlen=KEPT_STATES)
        self.subs = [
            session.declare_subscriber(topics.handover_outcome, self._on_outcome),
            session.declare_subscriber(topics.gripper_module_state, self._on_module),
        ]
        if joints:
            self.subs.append(session.declare_subscriber(
                topics.joint_state, lambda sample: self.states.append(
                    sample.payload.to_bytes())))

    def _on_outcome(self, sample) -> None:
        with self.lock:
            self.outcome = m.HandoverOutcome.decode(sample.payload.to_bytes())

    def _on_module(self, sample) -> None:
        state = m.GripperModuleState.decode(sample.payload.to_bytes())
        with self.lock:
            # The module's own report of the tick it sees the object held carries both
            # errors (Table I: "during the grasping"; the fingers start closing up to
            # close_distance away). The last grasp counts (an object that slipped out
            # is grasped again).
            if state.phase == "grasped" and self._phase != "grasped":
                self.at_grasp = state
            self._phase = state.phase

    def errors(self) -> tuple[float | None, float | None]:
        """(e_d cm, e_theta deg) when the fingers closed on the object (Table I)."""
        with self.lock:
            s = self.at_grasp
        if s is None or not s.has_target:
            return None, None
        return 100 * s.max_pair_distance, math.degrees(s.rotation_error)

    def q_at(self, t: float) -> list[float] | None:
        """The arm's joints (rad) in the last state stamped at or before t, if kept."""
        for raw in reversed(list(self.states)):
            state = m.JointState.decode(raw)
            if state.stamp <= t + 1e-9:
                return state.q.tolist()
        return None

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()


def handover_plan(obj: str, motion: str, seed: int, profile: str, logs: Path, *,
                  endpoint: str, udp: int, prefix: str, timing: str = "lockstep",
                  record: bool = True, capture: bool = False, replay: Path | None = None,
                  controller: str = "standalone", robot: str = "panda",
                  reflexes: bool = True, wall_origin: float | None = None
                  ) -> tuple[Launch, ...]:
    """The processes of one handover (configs/cells/demo.toml), with simbot the router
    at `endpoint` and the simulated headset on UDP port `udp`; files under `logs`.
    `wall_origin`: a replay's capture start (epoch s), for its recording's wall_time."""
    return plan(load_cell("demo"), {
        "wall_origin": None if wall_origin is None else f"{wall_origin:.6f}",
        "prefix": prefix, "endpoint": endpoint, "timing": timing, "controller": controller,
        "profile": profile, "robot": robot, "object": obj, "motion": motion, "seed": seed,
        "replay": replay, "cooperative": bring_for(profile) is not None, "udp": udp,
        "headset_key": logs / "headset.key",
        "pairing": logs / "pairing.json", "wait": WAIT,
        "capture": logs / "headset.hcap" if capture else None, "reflexes": reflexes,
        "record": record, "recording": logs / "session.rrd" if record else None})


def run_handover(obj: str, motion: str, seed: int, profile: str, out: Path,
                 timeout_s: float, timing: str = "lockstep", record: bool = True,
                 capture: bool = False, replay: Path | None = None,
                 controller: str = "standalone", robot: str = "panda",
                 joints: bool = False, reflexes: bool = True,
                 wall_origin: float | None = None) -> dict:
    """One handover with every service its own process, on the arm `robot` (panda, fr3).
    `capture`: the bridge writes the headset stream to <logs>/headset.hcap. `replay`: the
    person and the headset do what that capture holds, instead of `motion` and `seed`.
    `controller`: "standalone" (the controller service, one Zenoh hop from simbot) or
    "hosted" (the controller stack in simbot's loop; realtime only). `joints`: also
    report the arm's joints when the fingers closed on the object (q_at_t_a, rad).
    `reflexes`: False runs simbot --no-reflexes (the arm does not stop at its limits).
    `wall_origin`: a replay's capture start (epoch s): its recording is on wall_time too."""
    if controller == "hosted" and timing != "realtime":
        raise ValueError("the hosted controller runs in realtime only")
    endpoint, udp = f"tcp/127.0.0.1:{free_port()}", free_udp_port()
    bus = BusConfig(mode="client", connect=(endpoint,),
                    prefix=f"handover/demo/{uuid.uuid4().hex[:10]}")
    logs = out / (f"{obj}-{motion}-{seed}" if replay is None else f"replay-{replay.stem}")
    logs.mkdir(parents=True, exist_ok=True)
    recording = logs / "session.rrd" if record else None
    with ServiceGroup() as group:
        # The simulated headset is paired with the bridge beforehand, by a key in the logs.
        preshared_pair(logs / "pairing.json", logs / "headset.key", "simulated-headset")
        group.start_all(handover_plan(obj, motion, seed, profile, logs, endpoint=endpoint,
                                      udp=udp, prefix=bus.prefix, timing=timing,
                                      record=record, capture=capture, replay=replay,
                                      controller=controller, robot=robot,
                                      reflexes=reflexes, wall_origin=wall_origin), logs)
        wait_for_listener(group, endpoint)  # a client session would wait for ever
        with open_session(bus) as session:
            watcher = Watcher(session, bus.topics, joints)
            token = session.liveliness().declare_token(bus.topics.alive("demo"))

            def decided() -> bool:
                group.check_alive()
                return watcher.outcome is not None

            wait_until(decided, timeout_s, poll_s=0.05)
            watcher.close()
            token.undeclare()
    o = watcher.outcome
    e_d, e_theta = watcher.errors()
    t_a = o.t_a if o and o.t_a >= 0 else None
    return {
        "object": obj, "motion": motion, "seed": seed,
        "success": bool(o and o.success),
        "failure": (o.failure or None) if o else "no verdict",
        "t_a_s": t_a,
        "e_d_cm": e_d, "e_theta_deg": e_theta, "timing": timing, "controller": controller,
        "robot": robot,
        "logs": str(logs),
        "recording": str(recording) if recording else None,
        "capture": str(logs / "headset.hcap") if capture else None,
        **({"q_at_t_a": watcher.q_at(t_a) if t_a is not None else None} if joints else {}),
    }


def format_table(rows: list[dict]) -> str:
    def num(v, fmt):
        return "-" if v is None else format(v, fmt)

    lines = [f"{'object':14s} {'motion':16s} {'result':16s} {'t_a':>7s} {'e_d':>8s} "
             f"{'e_theta':>8s}"]
    for r in rows:
        result = "success" if r["success"] else f"fail: {r['failure']}"
        lines.append(f"{r['object']:14s} {r['motion']:16s} {result:16s} "
                     f"{num(r['t_a_s'], '6.2f')}s {num(r['e_d_cm'], '6.2f')}cm "
                     f"{num(r['e_theta_deg'], '6.1f')}deg")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="handover demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--object", action="append", help="a catalog object (repeatable); "
                   "default: the paper's four")
    p.add_argument("--motion", choices=MOTION_KINDS,
                   help="the person's motion for every handover (default: translation and "
                        "rotation in turn)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--profile", default="authoritative")
    p.add_argument("--out", help="output folder (default: out/demo-<time>)")
    p.add_argument("--timing", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: deterministic for a seed; realtime: wall clock")
    p.add_argument("--controller", choices=("auto", "standalone", "hosted"), default="auto",
                   help="where the controller runs: its own service (standalone) or "
                        "simbot's loop (hosted, realtime only); auto: hosted in realtime")
    add_robot_argument(p)
    p.add_argument("--timeout-s", type=float, default=120.0,
                   help="wall-clock limit per handover")
    p.add_argument("--no-record", action="store_true",
                   help="do not record the sessions in Rerun (.rrd)")
    p.add_argument("--capture", action="store_true",
                   help="also write each session's headset stream (headset.hcap), for "
                        "'handover replay'")
    args = p.parse_args(argv)
    catalog = load_catalog()
    if args.object:
        unknown = [o for o in args.object if o not in catalog]
        if unknown:
            raise SystemExit(f"unknown object {unknown[0]!r} (known: {sorted(catalog)})")
        plan = [(o, args.motion or ("translation", "rotation")[i % 2])
                for i, o in enumerate(args.object)]
    else:
        plan = [(o, args.motion or mo) for o, mo in DEFAULT_PLAN]
    out = Path(args.out or f"out/demo-{time.strftime('%Y%m%d-%H%M%S')}")
    out.mkdir(parents=True, exist_ok=True)
    controller = args.controller if args.controller != "auto" else \
        ("hosted" if args.timing == "realtime" else "standalone")
    if controller == "hosted" and args.timing != "realtime":
        raise SystemExit("--controller hosted runs in realtime only (--timing realtime)")
    rows = []
    for obj, motion in plan:
        print(f"handing over {obj} ({motion}) ...", flush=True)
        rows.append(run_handover(obj, motion, args.seed, args.profile, out, args.timeout_s,
                                 args.timing, not args.no_record, args.capture,
                                 controller=controller, robot=args.robot))
    (out / "summary.json").write_text(json.dumps(rows, indent=2))
    print()
    print(format_table(rows))
    print(f"\nsummary: {out / 'summary.json'}; service logs: {out}/<object>-<motion>-<seed>/")
    if not args.no_record:
        print(f"recordings: {out}/<object>-<motion>-<seed>/session.rrd "
              "(open one with 'handover view FILE')")
    return 0 if all(r["success"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
