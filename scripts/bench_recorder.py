#!/usr/bin/env python3
"""The recorder's core on its own, as fast as it goes: what a second of a realtime cell's
streams costs it in memory, file size and CPU, without Zenoh.

Feeds SessionRecorder the streams of a realtime cell at their rates (joint state, torque
command, control status, alpha and the module's state at 1 kHz; diagnostics, hand target
and grasp preview at 100 Hz; the hand skeleton at 72 Hz), stamped as the cell would stamp
them, flushing once a second as the service does, into a single file or into segments
(services.recorder.segments) rolled every --segment-s simulated seconds. Prints, every
--report-s: the resident set size (VmRSS) and its growth since the end of the warm-up,
the bytes written per simulated second, and the CPU per simulated second.

    .venv/bin/python scripts/bench_recorder.py --seconds 600            # defaults
    .venv/bin/python scripts/bench_recorder.py --scene-hz 0 --single    # as before
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import rerun as rr  # noqa: E402

from handover.procs import machine  # noqa: E402
from services.recorder.core import SessionRecorder
from services.recorder.draw import Scale  # noqa: E402
from services.recorder.layout import blueprint  # noqa: E402
from services.recorder.rows import SCENE_HZ  # noqa: E402
from services.recorder.segments import Segments, Verdict  # noqa: E402
from services.recorder.service import SEGMENT_S  # noqa: E402
from shared import components as table  # noqa: E402
from shared import messages as m  # noqa: E402
from shared.catalog import load_catalog  # noqa: E402
from shared.params import load_profile  # noqa: E402

POSE = np.array([0.5, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0])


def rss_mib() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def stream(recording_id: str) -> rr.RecordingStream:
    return rr.RecordingStream("bench-recorder", recording_id=recording_id)


def fast_messages(rng: np.random.Generator, seq: int, t: float) -> list[tuple[str, object]]:
    q = rng.normal(size=7) * 0.1
    z3 = rng.normal(size=(3, 3)) * 0.1
    return [
        ("joint_state", m.JointState(stamp=t, seq=seq, q=q, dq=q, tau=q, tau_ext=q,
                                     gripper_width=0.08,
                                     robot_adds_gravity=False, holding=False)),
        ("torque_command", m.TorqueCommand(stamp=t, seq=seq, tau=q)),
        ("control_status", m.ControlStatus(
            stamp=t, seq=seq, pair_distances=np.abs(q[:3]), gripper_points=z3,
            target_points=z3, tracking=True, has_target=True, alpha=0.1,
            joint_limit_torque=0.0, tau_ext=q, clipped=False, compute_us=30.0)),
        ("alpha", m.Alpha(stamp=t, alpha=0.1)),
        ("gripper_module_state", m.GripperModuleState(
            stamp=t, phase="approach", alpha=0.1, hand_speed=0.05, hand_tracked=True,
            max_pair_distance=0.2, has_target=True, reason="", rotation_error=0.1,
            request="")),
    ]


def slow_messages(rng: np.random.Generator, seq: int, t: float, layout) -> list:
    joints = np.column_stack([rng.normal(size=(26, 3)) * 0.02 + POSE[:3], np.ones(26)])
    return [
        ("diagnostics", table.diagnostics(
            layout, rng.normal(size=layout.size), stamp=t, seq=seq, tau=np.zeros(7),
            alpha=0.1, compute_us=30.0, tracking=True, clipped=False)),
        ("hand_target", m.HandTarget(stamp=t, grasp_pose=POSE, twist=np.zeros(6),
                                     palm_pose=POSE, tracking=True, object="banana",
                                     hand_joints=joints, grasp_tilt=0.0)),
        ("grasp_preview", m.GraspPreview(stamp=t, grasp_pose=POSE, heading_pose=POSE,
                                         alpha=0.1, tracking=True)),
    ]


def skeleton(rng: np.random.Generator, t: float) -> m.HandSkeleton:
    joints = np.tile(POSE, (26, 1))
    joints[:, :3] += rng.normal(size=(26, 3)) * 0.02
    return m.HandSkeleton(stamp=t, joints=joints, valid=np.ones(26), radii=np.full(26, 0.01),
                          tracking=True, hand="right")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=600.0, help="simulated seconds")
    p.add_argument("--warmup", type=float, default=60.0, help="growth counts after this")
    p.add_argument("--report-s", type=float, default=60.0)
    p.add_argument("--scene-hz", type=float, default=SCENE_HZ, help="0: the scene at full rate")
    p.add_argument("--single", action="store_true", help="one file, no segments")
    p.add_argument("--segment-s", type=float, default=SEGMENT_S, help="the rolling segment")
    p.add_argument("--out", type=Path, help="where to write (default: a temporary folder)")
    args = p.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench-recorder-"))
    out.mkdir(parents=True, exist_ok=True)
    profile = load_profile("authoritative")
    layout = table.tick_layout(n_rep=len(profile.controller.repulsors), n_tips=2)
    segments = None if args.single else Segments(out / "segments", stream, blueprint(),
                                                 args.segment_s)
    if segments is None:
        rec = stream("bench-recorder")
        rec.save(str(out / "session.rrd"), default_blueprint=blueprint())
    else:
        rec = segments.stream
    core = SessionRecorder(rec, "realtime", Scale.from_profile(profile), load_catalog(),
                           scene_hz=args.scene_hz)
    if segments is not None:
        segments.write_model(core.log_model)
        segments.start(0.0)
    core.log_static(model=segments is None)
    rng = np.random.default_rng(0)
    t0, cpu0 = time.time(), time.process_time()
    base = written_at_warmup = None
    print(f"machine: {machine()}; scene {args.scene_hz:g} Hz; "
          f"{'one file' if segments is None else f'segments of {args.segment_s:g} s'}")
    for k in range(int(args.seconds * 1000)):
        t = t0 + k * 0.001
        for kind, msg in fast_messages(rng, k, t):
            core.record(kind, msg, t)
        if k % 10 == 0:
            for kind, msg in slow_messages(rng, k, t, layout):
                core.record(kind, msg, t)
        if k % 14 == 0:  # 72 Hz
            core.record("hand_skeleton", skeleton(rng, t), t)
        if k % 1000 == 999:  # the service's once-a-second flush
            core.flush()
            core.rec.flush()
            if segments is not None:
                segments.follow(core, k * 0.001)
        simulated = (k + 1) / 1000
        if simulated == args.warmup:
            base, written_at_warmup = rss_mib(), written(out)
        if k % int(args.report_s * 1000) == int(args.report_s * 1000) - 1:
            cpu = (time.process_time() - cpu0) / simulated
            line = f"{simulated:6.0f} s  RSS {rss_mib():7.1f} MiB"
            if base is not None:
                rate = (written(out) - written_at_warmup) / max(simulated - args.warmup, 1e-9)
                line += f" (+{rss_mib() - base:6.1f} since the warm-up)  {rate / 1e6:5.3f} MB/s"
            print(f"{line}  CPU {cpu * 100:5.1f} % of a core per simulated second",
                  flush=True)
    core.flush()
    if segments is not None:
        segments.finish(core, args.seconds, Verdict("stopped"))
    else:
        rec.flush()
        rec.disconnect()
    return 0


def written(out: Path) -> int:
    return sum(f.stat().st_size for f in out.rglob("*.rrd"))


if __name__ == "__main__":
    sys.exit(main())
