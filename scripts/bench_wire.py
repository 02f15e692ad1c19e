#!/usr/bin/env python3
"""Benchmark the wire codec of the 1 kHz messages: construct, encode, decode, timed per call.

For JointState, TorqueCommand, ControlStatus and ControllerDiagnostics, prints the p50 and
p99 (microseconds) of a validated construction `Cls(**fields)` (what a publisher pays
before encoding), of `msg.encode()` and of `Cls.decode(payload)`, over --iterations calls
each, with the payload size. The figures of the previous implementation (a hand-written
field-by-field validator over msgpack maps) are in docs/performance.md.

    .venv/bin/python scripts/bench_wire.py [--iterations 20000]

p99 is at the mercy of the host: on a loaded machine, compare runs made in one minute.
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from shared.components import tick_layout

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from handover.procs import machine  # noqa: E402
from shared import messages as m  # noqa: E402

DIAGNOSTICS = tick_layout(n_rep=1, n_tips=2)
NAMES = ("JointState", "TorqueCommand", "ControlStatus", "ControllerDiagnostics")


# --- what is measured --------------------------------------------------------------------


def sample_fields(rng: np.random.Generator) -> dict[str, dict[str, Any]]:
    """Typical field values of each message (arrays as a controller would make them)."""

    def v(*shape: int) -> np.ndarray:
        return rng.normal(size=shape)

    return {
        "JointState": dict(stamp=12.345, seq=12345, q=v(7), dq=v(7), tau=v(7),
                           tau_ext=v(7), gripper_width=0.08, robot_adds_gravity=False,
                           holding=False),
        "TorqueCommand": dict(stamp=12.345, seq=12345, tau=v(7)),
        "ControlStatus": dict(stamp=12.345, seq=12345, pair_distances=np.abs(v(3)),
                              gripper_points=v(3, 3), target_points=v(3, 3), tracking=True,
                              has_target=True, alpha=0.05, joint_limit_torque=0.25,
                              tau_ext=v(7), clipped=False, compute_us=85.0),
        # One palm sphere and the two finger pads, as the authoritative profile's tick.
        "ControllerDiagnostics": dict(
            stamp=12.345, seq=12345, values=v(DIAGNOSTICS.size), n_repulsors=1, n_tips=2,
            layout=DIAGNOSTICS.identity, tau=v(7), alpha=0.05, compute_us=85.0,
            tracking=True, clipped=False),
    }


def percentiles(fn, arg, n: int) -> tuple[float, float]:
    """p50 and p99 (us) of n calls of fn(arg), each timed on its own."""
    clock = time.perf_counter_ns
    out = np.empty(n)
    for _ in range(min(n, 1000)):  # warm up
        fn(arg)
    for i in range(n):
        t0 = clock()
        fn(arg)
        out[i] = clock() - t0
    p50, p99 = np.percentile(out, [50, 99]) / 1000.0
    return float(p50), float(p99)


def timer_overhead_us(n: int) -> float:
    clock = time.perf_counter_ns
    out = np.empty(n)
    for i in range(n):
        t0 = clock()
        out[i] = clock() - t0
    return float(np.median(out)) / 1000.0


def bench(cls: type, fields: dict[str, Any], n: int) -> tuple[list[tuple[float, float]], int]:
    """[(p50, p99) of construct, encode, decode], payload bytes."""
    msg = cls(**fields)
    payload = msg.encode()
    cls.decode(payload)  # must be valid
    return [percentiles(lambda f: cls(**f), fields, n),
            percentiles(lambda x: x.encode(), msg, n),
            percentiles(cls.decode, payload, n)], len(payload)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--iterations", type=int, default=20000)
    args = ap.parse_args()
    fields = sample_fields(np.random.default_rng(0))
    gc.collect()
    print(f"machine: {machine()}")
    print(f"{args.iterations} calls each; timer overhead {timer_overhead_us(10000):.3f} us "
          "(included)")
    print(f"{'message':22s} {'bytes':>5s}" + "".join(
        f"   {what + ' p50':>13s} {'p99':>6s}" for what in ("construct", "encode", "decode")))
    for name in NAMES:
        times, size = bench(getattr(m, name), fields[name], args.iterations)
        print(f"{name:22s} {size:5d}" + "".join(
            f"   {p50:13.2f} {p99:6.2f}" for p50, p99 in times))
    return 0


if __name__ == "__main__":
    sys.exit(main())
