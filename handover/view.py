"""`handover view FILE`: open a session recording (.rrd) in the Rerun viewer.

`handover view DIR`: a segmented recording (a .rrd per handover and index.csv, as
`handover run` writes them): `--list` its segments (the default), `--failed` opens the
failed ones, `--at 14:32` the one that holds that time, `--last` the newest.

The recording carries its own layout (3D scene, plots, event log). `--web` serves the
viewer to a browser instead, for a machine without a display (e.g. the robot PC over
ssh). It has no authentication: whoever reaches the port sees the whole session, so it
listens on loopback only (open it with an ssh tunnel: `ssh -L 9090:localhost:9090 -L
9876:localhost:9876 robot-pc`); `--bind 0.0.0.0` opens it to the network. `--check`
only reads the file back and prints what it holds, without a viewer.
"""

from __future__ import annotations

import argparse
import collections
import subprocess
import sys
from pathlib import Path

from services.recorder.segments import LAYOUT, Entry, covering, read_index
from shared.ports import is_loopback


def summarize(path: Path) -> dict[str, int]:
    """Rows per entity (static data excluded), read back with Rerun's own reader."""
    import rerun.chunk as rc

    rows: collections.Counter[str] = collections.Counter()
    for chunk in rc.RrdReader(path).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] += chunk.num_rows
    return dict(rows)


def check_file(path: Path) -> str | None:
    """Why `path` cannot be viewed, or None."""
    if not path.is_file():
        return f"{path}: no such file"
    if path.suffix != ".rrd":
        return f"{path}: not a Rerun recording (.rrd)"
    with path.open("rb") as f:
        magic = f.read(4)
    if magic not in (b"RRF2", b"RRF3", b"RRIO"):
        return f"{path}: not a Rerun recording (starts with {magic!r})"
    return None


def list_segments(entries: list[Entry]) -> str:
    """The segments as a table: start, end, outcome, object, t_a, file."""
    lines = [f"{'start':19}  {'end':8}  {'outcome':10}  {'object':16}  {'t_a':>6}  file"]
    for e in entries:
        outcome = e.outcome + (f" ({e.failure})" if e.failure else "")
        lines.append(f"{e.start:19}  {e.end[11:]:8}  {outcome:10}  {e.object or '-':16}  "
                     f"{e.t_a or '-':>6}  {e.file}")
    return "\n".join(lines)


def select_segments(directory: Path, args: argparse.Namespace) -> list[Path] | str:
    """The segment files asked for, or why there are none."""
    try:
        entries = read_index(directory)
        if args.at:
            entries = covering(entries, args.at)
    except (FileNotFoundError, ValueError) as exc:
        return str(exc)
    if args.failed:
        entries = [e for e in entries if e.failed]
    if args.last:
        entries = entries[-1:]
    if not entries:
        return f"{directory}: no segment is " + ("failed" if args.failed else "selected")
    # Each with its session's robot model (the segments share one file of meshes) and the
    # directory's layout.
    models = dict.fromkeys(e.model for e in entries if e.model and (directory / e.model).is_file())
    layout = [directory / LAYOUT] if (directory / LAYOUT).is_file() else []
    return layout + [directory / m for m in models] + [directory / e.file for e in entries]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="handover view", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path,
                   help="a session recording (.rrd), or a directory of segments")
    p.add_argument("--list", action="store_true",
                   help="a directory: list its segments (time, outcome, object, t_a)")
    p.add_argument("--failed", action="store_true", help="a directory: the failed segments")
    p.add_argument("--at", metavar="TIME",
                   help="a directory: the segment that holds TIME (HH:MM[:SS], any day; or "
                        "YYYY-mm-ddTHH:MM[:SS])")
    p.add_argument("--last", action="store_true", help="a directory: the newest segment")
    p.add_argument("--web", action="store_true", help="serve the viewer to a browser")
    p.add_argument("--bind", default="127.0.0.1", metavar="HOST",
                   help="--web: the address the page and its data stream listen on "
                        "(default: loopback only; 0.0.0.0 serves every interface, "
                        "unauthenticated)")
    p.add_argument("--web-port", type=int, default=9090,
                   help="--web: the viewer page's HTTP port")
    p.add_argument("--grpc-port", type=int, default=9876,
                   help="--web: the port the page reads the recording from")
    p.add_argument("--check", action="store_true",
                   help="print the entities and their row counts, open no viewer")
    args = p.parse_args(argv)
    if args.file.is_dir():
        if args.list or not (args.failed or args.at or args.last):
            try:
                print(list_segments(read_index(args.file)))
            except (FileNotFoundError, ValueError) as exc:
                print(f"handover view: {exc}", file=sys.stderr)
                return 2
            return 0
        chosen = select_segments(args.file, args)
    else:
        chosen = [args.file]
    problem = chosen if isinstance(chosen, str) else next(
        filter(None, map(check_file, (p for p in chosen if p.name != LAYOUT))), None)
    if problem:
        print(f"handover view: {problem}", file=sys.stderr)
        return 2
    if args.check:
        for path in chosen:
            if path.name == LAYOUT:
                print(f"layout: {path.name}")
                continue
            if path.name.endswith("-robot.rrd"):
                print(f"robot model: {path.name}")
                continue
            if len(chosen) > 1:
                print(path.name)
            for entity, n in sorted(summarize(path).items()):
                print(f"{n:8d}  {entity}")
        return 0
    cmd = [sys.executable, "-m", "rerun", *map(str, chosen)]
    if args.web:
        # Rerun itself binds every interface unless told otherwise.
        cmd += ["--web-viewer", "--bind", args.bind, "--web-viewer-port", str(args.web_port),
                "--port", str(args.grpc_port)]
        reach = ("this machine only" if is_loopback(args.bind)
                 else "the network, without authentication")
        print(f"serving the viewer on http://{args.bind}:{args.web_port} to {reach}; "
              "Ctrl-C stops it", flush=True)
    try:
        return subprocess.call(cmd)
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
