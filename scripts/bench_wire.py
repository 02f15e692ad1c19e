#!/usr/bin/env python3
"""Benchmark the wire codec of the 1 kHz messages: construct, encode, decode, timed per call.

For JointState, TorqueCommand, ControlStatus and ControllerDiagnostics, prints the p50 and
p99 (microseconds) of a validated construction `Cls(**fields)` (what a publisher pays
before encoding), of `msg.encode()` and of `Cls.decode(payload)`, over --iterations calls
each, with the payload size. Unless --no-baseline, it measures the same for the previous
implementation (a hand-written field-by-field validator over msgpack maps, kept in this
script only as a reference) and checks that both put the same bytes on the wire.

    .venv/bin/python scripts/bench_wire.py [--iterations 20000] [--no-baseline]

p99 is at the mercy of the host: on a loaded machine, compare the two implementations of
one run rather than runs at different times.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import msgpack
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from handover.procs import machine  # noqa: E402
from shared import messages as m  # noqa: E402

NAMES = ("JointState", "TorqueCommand", "ControlStatus", "ControllerDiagnostics")


# --- the previous implementation, as a baseline only -------------------------------------


class _LegacyError(ValueError):
    pass


@dataclass(frozen=True)
class _Scalar:
    lo: float = -math.inf
    hi: float = math.inf

    def check(self, name: str, v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise _LegacyError(f"{name}: expected a number, got {type(v).__name__}")
        v = float(v)
        if not math.isfinite(v):
            raise _LegacyError(f"{name}: not finite ({v})")
        if not self.lo <= v <= self.hi:
            raise _LegacyError(f"{name}: {v} outside [{self.lo}, {self.hi}]")
        return v

    def wire(self, v: float) -> float:
        return float(v)


@dataclass(frozen=True)
class _Count:
    def check(self, name: str, v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise _LegacyError(f"{name}: expected a non-negative integer, got {v!r}")
        return int(v)

    def wire(self, v: int) -> int:
        return int(v)


@dataclass(frozen=True)
class _Flag:
    def check(self, name: str, v: Any) -> bool:
        if not isinstance(v, bool):
            raise _LegacyError(f"{name}: expected true/false, got {v!r}")
        return v

    def wire(self, v: bool) -> bool:
        return bool(v)


def _legacy_finite(name: str, a: np.ndarray) -> np.ndarray:
    if not math.isfinite(float(a.sum())) and not np.isfinite(a).all():
        raise _LegacyError(f"{name}: contains non-finite values")
    return a


@dataclass(frozen=True)
class _Array:
    shape: tuple[int, ...]
    max_rows: int = 64

    def __post_init__(self) -> None:
        object.__setattr__(self, "_row", int(np.prod(self.shape[1:])) if len(self.shape) > 1
                           else 1)
        object.__setattr__(self, "_size", int(np.prod(self.shape)))

    def check(self, name: str, v: Any) -> np.ndarray:
        if isinstance(v, bytes | bytearray | memoryview):
            return self._from_bytes(name, bytes(v))
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            raise _LegacyError(f"{name}: not a numeric array") from None
        if a.ndim == 1 and len(self.shape) == 2 and self.shape[0] == -1 and a.size == 0:
            a = a.reshape(0, self.shape[1])
        want = self.shape
        if want[0] == -1:
            ok = a.shape[1:] == want[1:] and a.shape[0] <= self.max_rows
        else:
            ok = a.shape == want
        if not ok:
            raise _LegacyError(f"{name}: shape {a.shape}, expected {want}")
        return _legacy_finite(name, a)

    def _from_bytes(self, name: str, raw: bytes) -> np.ndarray:
        if len(raw) % 8:
            raise _LegacyError(f"{name}: {len(raw)} bytes is not a whole number of float64")
        n = len(raw) // 8
        if self.shape[0] == -1:
            if n % self._row or n // self._row > self.max_rows:
                raise _LegacyError(f"{name}: {n} values do not fill the rows")
            shape = (n // self._row, *self.shape[1:])
        else:
            shape = self.shape
            if n != self._size:
                raise _LegacyError(f"{name}: {n} values, expected {shape}")
        return _legacy_finite(name, np.frombuffer(raw, dtype="<f8").reshape(shape))

    def wire(self, v: np.ndarray) -> bytes:
        return np.ascontiguousarray(v, dtype="<f8").tobytes()


class _LegacyMessage:
    SCHEMA: ClassVar[dict[str, Any]]
    VERSION: ClassVar[int] = 1

    def __post_init__(self) -> None:
        for name, spec in self.SCHEMA.items():
            object.__setattr__(self, name, spec.check(name, getattr(self, name)))

    def encode(self) -> bytes:
        body: dict[str, Any] = {"_t": type(self).__name__, "_v": self.VERSION}
        for name, spec in self.SCHEMA.items():
            body[name] = spec.wire(getattr(self, name))
        return msgpack.packb(body, use_bin_type=True)

    @classmethod
    def decode(cls, data: bytes) -> _LegacyMessage:
        if not isinstance(data, bytes | bytearray | memoryview):
            raise _LegacyError("payload is not bytes")
        if len(data) > m.MAX_MESSAGE_BYTES:
            raise _LegacyError("too large")
        try:
            body = msgpack.unpackb(data, raw=False, strict_map_key=True)
        except Exception:
            raise _LegacyError("not msgpack") from None
        if not isinstance(body, dict):
            raise _LegacyError("expected a map")
        kind, version = body.pop("_t", None), body.pop("_v", None)
        if kind != cls.__name__:
            raise _LegacyError(f"message type is {kind!r}")
        if version != cls.VERSION:
            raise _LegacyError(f"schema version {version!r}")
        missing = [n for n in cls.SCHEMA if n not in body]
        if missing:
            raise _LegacyError(f"missing field {missing[0]}")
        extra = sorted(str(k) for k in body if k not in cls.SCHEMA)
        if extra:
            raise _LegacyError(f"unknown field {extra[0]}")
        return cls(**body)

    def replace(self, **changes: Any) -> _LegacyMessage:
        return dataclasses.replace(self, **changes)


def _v(n: int) -> _Array:
    return _Array((n,))


def _legacy(name: str, schema: dict[str, Any]) -> type[_LegacyMessage]:
    cls = dataclasses.make_dataclass(name, [(f, Any) for f in schema], bases=(_LegacyMessage,),
                                     frozen=True, eq=False)
    cls.SCHEMA = schema
    return cls


_P3 = _Array((3, 3))
LEGACY = {
    "JointState": _legacy("JointState", {
        "stamp": _Scalar(0.0), "seq": _Count(), "q": _v(7), "dq": _v(7), "tau": _v(7),
        "gripper_width": _Scalar(-0.001, 0.081), "robot_adds_gravity": _Flag(),
        "holding": _Flag()}),
    "TorqueCommand": _legacy("TorqueCommand", {
        "stamp": _Scalar(0.0), "seq": _Count(), "tau": _v(7)}),
    "ControlStatus": _legacy("ControlStatus", {
        "stamp": _Scalar(0.0), "seq": _Count(), "pair_distances": _v(3),
        "gripper_points": _P3, "target_points": _P3, "tracking": _Flag(),
        "has_target": _Flag(), "alpha": _Scalar(0.0, 0.5), "joint_limit_torque": _Scalar(0.0),
        "clipped": _Flag(), "compute_us": _Scalar(0.0)}),
    "ControllerDiagnostics": _legacy("ControllerDiagnostics", {
        "stamp": _Scalar(0.0), "seq": _Count(), "pair_distances": _v(3),
        "spring_main": _P3, "spring_snap": _P3, "damper": _P3,
        "repulsor_forces": _Array((-1, 3), 16), "repulsor_centres": _Array((-1, 3), 16),
        "gripper_points": _P3, "target_points": _P3, "joint_damping": _v(7),
        "joint_limit": _v(7), "gravity": _v(7), "tau_request": _v(7), "tau": _v(7),
        "energy": _Scalar(), "alpha": _Scalar(0.0, 0.5), "compute_us": _Scalar(0.0),
        "tracking": _Flag(), "clipped": _Flag()}),
}


# --- what is measured --------------------------------------------------------------------


def sample_fields(rng: np.random.Generator) -> dict[str, dict[str, Any]]:
    """Typical field values of each message (arrays as a controller would make them)."""

    def v(*shape: int) -> np.ndarray:
        return rng.normal(size=shape)

    return {
        "JointState": dict(stamp=12.345, seq=12345, q=v(7), dq=v(7), tau=v(7),
                           gripper_width=0.08, robot_adds_gravity=False, holding=False),
        "TorqueCommand": dict(stamp=12.345, seq=12345, tau=v(7)),
        "ControlStatus": dict(stamp=12.345, seq=12345, pair_distances=np.abs(v(3)),
                              gripper_points=v(3, 3), target_points=v(3, 3), tracking=True,
                              has_target=True, alpha=0.05, joint_limit_torque=0.25,
                              clipped=False, compute_us=85.0),
        "ControllerDiagnostics": dict(
            stamp=12.345, seq=12345, pair_distances=np.abs(v(3)), spring_main=v(3, 3),
            spring_snap=v(3, 3), damper=v(3, 3), repulsor_forces=v(1, 3),
            repulsor_centres=v(1, 3), gripper_points=v(3, 3), target_points=v(3, 3),
            joint_damping=v(7), joint_limit=v(7), gravity=v(7), tau_request=v(7), tau=v(7),
            energy=0.5, alpha=0.05, compute_us=85.0, tracking=True, clipped=False),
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
    ap.add_argument("--no-baseline", dest="baseline", action="store_false",
                    help="skip the previous implementation")
    args = ap.parse_args()
    fields = sample_fields(np.random.default_rng(0))
    impls = [("current", {n: getattr(m, n) for n in NAMES if hasattr(m, n)})]
    if args.baseline:
        impls.append(("baseline", LEGACY))
    gc.collect()
    print(f"machine: {machine()}")
    print(f"{args.iterations} calls each; timer overhead {timer_overhead_us(10000):.3f} us "
          "(included)")
    print(f"{'message':22s} {'impl':8s} {'bytes':>5s}" + "".join(
        f"   {what + ' p50':>13s} {'p99':>6s}" for what in ("construct", "encode", "decode")))
    for name in NAMES:
        for impl, classes in impls:
            if name not in classes:
                print(f"{name:22s} {impl:8s}   (not defined)")
                continue
            times, size = bench(classes[name], fields[name], args.iterations)
            print(f"{name:22s} {impl:8s} {size:5d}" + "".join(
                f"   {p50:13.2f} {p99:6.2f}" for p50, p99 in times))
        if args.baseline and name in impls[0][1]:
            same = impls[0][1][name](**fields[name]).encode() == \
                LEGACY[name](**fields[name]).encode()
            print(f"{'':22s} same bytes on the wire as the baseline: {'yes' if same else 'NO'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
