#!/usr/bin/env python3
"""Does any service's memory grow while the simulated cell runs in realtime?

Starts `handover run sim` (simbot with a simulated person and headset, the headset
bridge, the controller (in simbot's loop or as its own service), the gripper module and,
unless --no-record, the recorder) on a free Zenoh port, headset port and topic prefix of
its own, and every --interval seconds samples the resident set size (VmRSS,
/proc/PID/status) of every process below the run process, each named by the module of
its command line (services.simbot.service, ...).

After the warm-up it prints, per service: the RSS at the end of the warm-up and at the
end, the change in percent, whether that is flat (within --flat, default 5 %), and the
growth rate after the warm-up (least-squares slope, MiB/h), and the CPU it used after the
warm-up (user + system, /proc/PID/stat, in percent of one core). With --json it also
writes every sample.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from handover.procs import REPO_ROOT, free_udp_port, machine, private_cell_bus  # noqa: E402

MARGIN_S = 5.0  # the run lasts this much longer than the sampling: the last sample sees it
STOP_TIMEOUT_S = 120.0  # the recorder may take up to a minute to close its file


# --- /proc ---------------------------------------------------------------------------------

def parent_pids() -> dict[int, int]:
    """pid -> parent pid of every process, from /proc/*/stat."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:  # gone meanwhile
            continue
        # pid (comm) state ppid ...: comm may hold spaces and parentheses.
        fields = stat[stat.rindex(")") + 2:].split()
        out[int(entry)] = int(fields[1])
    return out


def descendants(root: int) -> list[int]:
    """Children, grandchildren, ... of `root`."""
    children: dict[int, list[int]] = {}
    for pid, ppid in parent_pids().items():
        children.setdefault(ppid, []).append(pid)
    found, todo = [], list(children.get(root, ()))
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo.extend(children.get(pid, ()))
    return sorted(found)


def process_name(pid: int) -> str | None:
    """The module of `python -m MODULE ...`, else the program's name (None if gone)."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    argv = [a.decode(errors="replace") for a in argv if a]
    if "-m" in argv[:-1]:
        return argv[argv.index("-m") + 1]
    return Path(argv[0]).name if argv else None


def cpu_s(pid: int) -> float | None:
    """User + system CPU time of `pid` so far, in seconds (None if it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()  # fields[11], [12]: utime, stime
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_kib(pid: int) -> int | None:
    """VmRSS of `pid` in KiB (None if it is gone or a zombie)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


# --- the run -------------------------------------------------------------------------------

def write_bus_files(out: Path) -> tuple[Path, Path, str]:
    """Bus files for a cell of its own (free TCP port, own prefix), and a free headset
    port: the run does not collide with another cell on this machine."""
    robot, local, _ = private_cell_bus(out, f"handover/rss/{uuid.uuid4().hex[:8]}")
    return robot, local, f"127.0.0.1:{free_udp_port()}"


def handover_command() -> list[str]:
    exe = Path(sys.executable).parent / "handover"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "handover"]


def run(duration_s: float, warmup_s: float, interval_s: float, out: Path,
        extra: list[str]) -> dict:
    robot_bus, local_bus, udp = write_bus_files(out)
    cmd = [*handover_command(), "run", "sim", "--duration", f"{duration_s + MARGIN_S:g}",
           "--logs", str(out), "--robot-bus", str(robot_bus), "--bus", str(local_bus),
           "--udp", udp, *extra]
    times = sorted({*(k * interval_s for k in range(int(duration_s // interval_s) + 1)),
                    warmup_s, duration_s})
    samples: list[dict] = []  # {"t": s, "rss_kib": {name: KiB}, "cpu_s": {name: s}}
    names: dict[int, str] = {}
    with open(out / "run.log", "w") as log:
        # The code beside this script, even if another checkout is installed (editable).
        path = os.pathsep.join(p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH")) if p)
        proc = subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT,
                                env=dict(os.environ, PYTHONPATH=path))
        t0 = time.monotonic()
        try:
            for t in times:
                while (left := t0 + t - time.monotonic()) > 0 and proc.poll() is None:
                    time.sleep(min(left, 0.5))
                if proc.poll() is not None:
                    break
                rss, cpu = {}, {}
                for pid in descendants(proc.pid):
                    name = names.get(pid) or process_name(pid)
                    kib = rss_kib(pid) if name else None
                    if kib is None:
                        continue
                    names[pid] = name
                    if name in rss:  # two processes of one module: tell them apart
                        name = f"{name}[{pid}]"
                    rss[name], cpu[name] = kib, cpu_s(pid)
                samples.append({"t": round(time.monotonic() - t0, 2), "rss_kib": rss,
                                "cpu_s": cpu})
                print(f"  t={samples[-1]['t']:6.1f} s  " + "  ".join(
                    f"{short(n)} {k / 1024:.1f}" for n, k in sorted(rss.items())) + "  (MiB)",
                    flush=True)
        except KeyboardInterrupt:
            print("interrupted: stopping the cell", file=sys.stderr)
        finally:
            if proc.poll() is None and time.monotonic() - t0 < duration_s:
                proc.send_signal(signal.SIGINT)  # stops every service, robot side first
            try:
                code = proc.wait(timeout=duration_s + MARGIN_S + STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                code = proc.wait()
    return {"machine": machine(), "command": cmd, "duration_s": duration_s,
            "warmup_s": warmup_s, "interval_s": interval_s, "run_exit_code": code,
            "samples": samples}


def short(module: str) -> str:
    """services.simbot.service -> simbot."""
    parts = module.split(".")
    return parts[1] if len(parts) == 3 and parts[0] == "services" else module


def slope_mib_per_h(points: list[tuple[float, float]]) -> float:
    """Least-squares slope of (t s, RSS KiB) in MiB/h (NaN with fewer than 2 points)."""
    if len(points) < 2:
        return float("nan")
    n = len(points)
    mt = sum(t for t, _ in points) / n
    mv = sum(v for _, v in points) / n
    var = sum((t - mt) ** 2 for t, _ in points)
    if var == 0:
        return float("nan")
    cov = sum((t - mt) * (v - mv) for t, v in points)
    return cov / var * 3600 / 1024


def analyse(result: dict, flat_pct: float) -> dict[str, dict]:
    """Per process: RSS at the end of the warm-up and at the end, change, flat, slope."""
    samples, warmup = result["samples"], result["warmup_s"]
    after = [s for s in samples if s["t"] >= warmup - 1.0]  # -1: scheduling jitter
    names = sorted({n for s in after for n in s["rss_kib"]})
    out = {}
    for name in names:
        series = [(s["t"], s["rss_kib"][name]) for s in after if name in s["rss_kib"]]
        if not series:
            continue
        (t_w, warm), (t_e, end) = series[0], series[-1]
        change = 100.0 * (end - warm) / warm if warm else float("nan")
        cpu = [(s["t"], s["cpu_s"][name]) for s in after
               if s["cpu_s"].get(name) is not None]
        busy = (100.0 * (cpu[-1][1] - cpu[0][1]) / (cpu[-1][0] - cpu[0][0])
                if len(cpu) > 1 and cpu[-1][0] > cpu[0][0] else float("nan"))
        out[name] = {"t_warmup_s": t_w, "rss_warmup_mib": warm / 1024, "t_end_s": t_e,
                     "rss_end_mib": end / 1024, "change_pct": change,
                     "flat": abs(change) <= flat_pct,
                     "slope_mib_per_h": slope_mib_per_h(series), "cpu_pct": busy}
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=660.0,
                   help="seconds of sampling in all, warm-up included (default 660)")
    p.add_argument("--warmup", type=float, default=60.0,
                   help="seconds before the reference sample (default 60)")
    p.add_argument("--interval", type=float, default=10.0, help="seconds between samples")
    p.add_argument("--flat", type=float, default=5.0,
                   help="largest change (%%) after the warm-up that counts as flat")
    p.add_argument("--motion", default="still", help="the simulated person's motion")
    p.add_argument("--object", default="cardboard_box")
    p.add_argument("--handovers", type=int, default=1000,
                   help="handovers one after the other (default: more than the run holds)")
    p.add_argument("--controller", choices=("hosted", "standalone"),
                   help="handover run's --controller (default: its own default)")
    p.add_argument("--no-record", action="store_true", help="run without the recorder")
    p.add_argument("--logs", help="keep the services' logs here (default: a temporary folder)")
    p.add_argument("--json", help="also write the figures and every sample to this file")
    args = p.parse_args()
    if not 0 <= args.warmup < args.duration or args.interval <= 0:
        p.error("need 0 <= --warmup < --duration and --interval > 0")
    extra = ["--motion", args.motion, "--object", args.object,
             "--handovers", str(args.handovers)]
    if args.controller:
        extra += ["--controller", args.controller]
    if args.no_record:
        extra.append("--no-record")
    print(f"machine: {machine()}")
    print(f"handover run sim for {args.duration:.0f} s, RSS every {args.interval:.0f} s, "
          f"warm-up {args.warmup:.0f} s", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.logs) if args.logs else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        result = run(args.duration, args.warmup, args.interval, out, extra)
        if result["run_exit_code"] != 0:
            tail = (out / "run.log").read_text(errors="replace").splitlines()[-20:]
            print(f"handover run exited with {result['run_exit_code']}:\n" + "\n".join(tail),
                  file=sys.stderr)
    result["flat_pct"] = args.flat
    result["services"] = analyse(result, args.flat)
    if not result["services"]:
        print("no sample after the warm-up: the run ended early", file=sys.stderr)
    print(f"{'process':34s} {'warm-up MiB':>12s} {'end MiB':>9s} {'change':>8s} "
          f"{'MiB/h':>7s}  flat (within {args.flat:g} %)  CPU (% of a core, after warm-up)")
    for name, r in result["services"].items():
        print(f"{name:34s} {r['rss_warmup_mib']:12.1f} {r['rss_end_mib']:9.1f} "
              f"{r['change_pct']:+7.2f}% {r['slope_mib_per_h']:7.1f}  "
              f"{'yes' if r['flat'] else 'NO ':4s}{'':24s}{r['cpu_pct']:5.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0 if result["run_exit_code"] == 0 and result["services"] else 1


if __name__ == "__main__":
    sys.exit(main())
