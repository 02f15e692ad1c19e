"""`handover view FILE`: open a session recording (.rrd) in the Rerun viewer.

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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="handover view", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path, help="a session recording (.rrd)")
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
    problem = check_file(args.file)
    if problem:
        print(f"handover view: {problem}", file=sys.stderr)
        return 2
    if args.check:
        for entity, n in sorted(summarize(args.file).items()):
            print(f"{n:8d}  {entity}")
        return 0
    cmd = [sys.executable, "-m", "rerun", str(args.file)]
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
