"""`handover replay CAPTURE`: a captured headset session, played back through the system.

The capture (written by the bridge with --capture, from a real headset or the simulated
one) drives both sides again: simbot's person moves the hand, and so the object, where the
headset saw the palm, and the headset datagrams go to the bridge exactly as they were
taken in. The controller, the gripper module and the bridge run as in any session, in
lockstep: a capture replayed twice gives the same handover, tick for tick. Prints the
outcome as the demo does; summary.json and the recording go to --out. A capture taken in
realtime holds its start's wall time: the replay's recording carries it (its rows are on
wall_time too, the capture's), so that it lines up with the session's segment of the
same moments in `handover view`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from handover.demo import format_table, run_handover
from shared.capture import CaptureError, read_capture


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="handover replay", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("capture", type=Path, help="a headset capture (.hcap)")
    p.add_argument("--profile", default="authoritative")
    p.add_argument("--out", help="output folder (default: out/replay-<time>)")
    p.add_argument("--no-record", action="store_true", help="do not record in Rerun")
    p.add_argument("--timeout-s", type=float, default=180.0,
                   help="wall-clock limit for the session")
    args = p.parse_args(argv)
    try:
        capture = read_capture(args.capture)
    except (CaptureError, FileNotFoundError) as exc:
        print(f"handover replay: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out or f"out/replay-{time.strftime('%Y%m%d-%H%M%S')}")
    out.mkdir(parents=True, exist_ok=True)
    print(f"replaying {args.capture}: {capture.object}, {len(capture.records)} datagrams over "
          f"{capture.duration_s:.1f} s ({capture.clock} clock) ...", flush=True)
    # A capture taken on a wall clock: the replay's recording is on that clock too
    # (wall_time), beside the session's own recording of the same moments.
    row = run_handover(capture.object, "replay", 0, args.profile, out, args.timeout_s,
                       record=not args.no_record, replay=args.capture.resolve(),
                       wall_origin=capture.started)
    (out / "summary.json").write_text(json.dumps([row], indent=2))
    print()
    print(format_table([row]))
    print(f"\nsummary: {out / 'summary.json'}; logs and recording: {row['logs']}")
    return 0 if row["success"] else 1


if __name__ == "__main__":
    sys.exit(main())
