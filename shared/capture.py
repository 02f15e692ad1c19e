"""Headset capture files: the raw headset stream of a session, as the bridge received it.

A capture is a gzip-compressed sequence of msgpack objects: first a header
    {"format": "vmc-handover headset capture", "version": 1, "object": <catalog name>,
     "clock": "sim" or "wall", "created": <ISO time>, "started": <epoch s>}
("started", on a wall clock only: the wall time of the first datagram, t = 0, so that a
replay's recording lines up with the session's; absent from older captures)
then one record per datagram, [t, datagram]: t (s) is when the bridge took it in, from
the start of the session (simulation time in lockstep, where the robot starts at 0; in
realtime, from the first datagram), and datagram is the bytes exactly as they arrived on
the headset protocol (docs/headset-protocol.md), a bad one included. Replaying a capture
sends every datagram again at its t.
"""

from __future__ import annotations

import gzip
import math
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import msgpack

FORMAT = "vmc-handover headset capture"
VERSION = 1
CLOCKS = ("sim", "wall")


class CaptureError(ValueError):
    """A capture file that cannot be read: not a capture, another version, or damaged."""


@dataclass(frozen=True)
class Capture:
    object: str
    clock: str
    created: str
    records: tuple[tuple[float, bytes], ...]  # (t s, datagram), in time order
    started: float | None = None  # the wall time (epoch s) of t = 0, on a wall clock

    @property
    def duration_s(self) -> float:
        return self.records[-1][0] if self.records else 0.0


class CaptureWriter:
    """Appends datagrams to a capture file as they arrive (flushed on close)."""

    def __init__(self, path: str | Path, object_name: str, clock: str) -> None:
        if clock not in CLOCKS:
            raise ValueError(f"capture clock {clock!r}: one of {CLOCKS}")
        self.path, self.clock = Path(path), clock
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = gzip.open(self.path, "wb")
        self._packer = msgpack.Packer(use_bin_type=True)
        # Written with the first datagram, whose wall time it holds (or on close).
        self._header = {"format": FORMAT, "version": VERSION, "object": object_name,
                        "clock": clock, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        self._t0: float | None = None
        self.count = 0

    def _write_header(self) -> None:
        self._file.write(self._packer.pack(self._header))
        self._header = None

    def write(self, t: float, datagram: bytes) -> None:
        """One datagram taken in at t (s; on a wall clock, any origin: the first datagram
        becomes 0)."""
        if self._t0 is None:
            self._t0 = t if self.clock == "wall" else 0.0
            if self.clock == "wall":
                self._header["started"] = time.time()
            self._write_header()
        self._file.write(self._packer.pack([float(t - self._t0), bytes(datagram)]))
        self.count += 1

    def close(self) -> None:
        if self._header is not None:
            self._write_header()
        self._file.close()


def _check_header(header, path: Path) -> None:
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise CaptureError(f"{path}: not a headset capture")
    if header.get("version") != VERSION:
        raise CaptureError(f"{path}: capture version {header.get('version')!r}, "
                           f"this reader knows {VERSION}")
    if header.get("clock") not in CLOCKS or not isinstance(header.get("object"), str):
        raise CaptureError(f"{path}: header lacks a valid clock or object")


def read_capture(path: str | Path) -> Capture:
    """The capture at `path`; CaptureError when it cannot be read, is not a capture, or
    is damaged (a broken compressed stream, a record that is not [t, datagram], a time
    that is not finite, records out of time order)."""
    path = Path(path)
    try:
        f = gzip.open(path, "rb")
    except OSError as exc:
        raise CaptureError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        with f:
            unpacker = msgpack.Unpacker(f, raw=False, max_buffer_size=1 << 26)
            header = next(unpacker, None)
            _check_header(header, path)
            records = []
            for item in unpacker:
                records.append(_record(item, len(records), path))
    except CaptureError:
        raise
    # zlib.error: a damaged deflate stream; EOFError: cut short; OSError: not gzip, or
    # a wrong checksum.
    except (OSError, EOFError, zlib.error, msgpack.UnpackException, ValueError) as exc:
        raise CaptureError(f"{path}: damaged capture ({exc})") from None
    if any(b[0] < a[0] for a, b in zip(records, records[1:])):
        raise CaptureError(f"{path}: records out of time order")
    started = header.get("started")
    if started is not None and not (isinstance(started, float) and math.isfinite(started)):
        raise CaptureError(f"{path}: header's started {started!r} is not a wall time")
    return Capture(header["object"], header["clock"], str(header.get("created", "")),
                   tuple(records), started)


def _record(item, index: int, path: Path) -> tuple[float, bytes]:
    if (not isinstance(item, list) or len(item) != 2
            or not isinstance(item[0], float) or not isinstance(item[1], bytes)):
        raise CaptureError(f"{path}: record {index} is not [t, datagram]")
    if not math.isfinite(item[0]):
        raise CaptureError(f"{path}: record {index}: time {item[0]} is not finite")
    return item[0], item[1]
