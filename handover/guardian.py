"""The guardian of a composition root's services: when the root dies, they die too.

handover.procs starts one guardian per process that starts services, as
`python -I -S guardian.py` (the standard library only, nothing of the project) with the
read end of a pipe as its stdin; it forks once, so that it is not the root's child.
The root writes one line per service process group:

    watch PGID GRACE_S      a service started (its own session and process group)
    forget PGID             it was stopped

and holds the write end. However the root ends (SIGKILL included), the kernel closes that
end and the guardian reads end-of-file. It then sends SIGTERM to every group still
watched (each service, and any child a service started in its group: the robot side
brakes on it), waits up to each group's grace, and sends SIGKILL to what is left, so a
service that ignores or hangs on SIGTERM does not survive either. Services also get
SIGTERM from the kernel itself (PR_SET_PDEATHSIG), so they stop even if this guardian is
gone; the guardian adds their children and the SIGKILL.
"""

from __future__ import annotations

import os
import signal
import sys
import time

POLL_S = 0.05


def members(pgid: int) -> bool:
    """Whether any live (not zombie) process is in group `pgid`. An orphaned zombie waits
    for a reaper that a container may not have, and takes no signal anyway."""
    try:
        entries = os.listdir("/proc")
    except OSError:
        entries = None
    if entries is None:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    for name in entries:
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as f:
                stat = f.read()
        except OSError:
            continue
        # pid (comm) state ppid pgrp ...: comm may hold spaces and parentheses.
        fields = stat[stat.rfind(b")") + 2:].split()
        if len(fields) > 2 and int(fields[2]) == pgid and fields[0] != b"Z":
            return True
    return False


def signal_group(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop_all(groups: dict[int, float]) -> None:
    """SIGTERM to every group; SIGKILL to each still alive after its grace."""
    start = time.monotonic()
    for pgid in groups:
        signal_group(pgid, signal.SIGTERM)
    left = dict(groups)
    while left:
        now = time.monotonic()
        for pgid, grace_s in list(left.items()):
            if not members(pgid):
                del left[pgid]
            elif now - start >= grace_s:
                signal_group(pgid, signal.SIGKILL)
                del left[pgid]
        if left:
            time.sleep(POLL_S)


def main() -> int:
    # Not a child of the root: a root's children are its services (tools count them),
    # and nobody would reap this process. The starter waits for the first half to exit.
    if os.fork() > 0:
        os._exit(0)
    # Its own session already keeps the terminal's Ctrl-C and hang-up away; be sure.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    groups: dict[int, float] = {}
    for line in sys.stdin.buffer:
        words = line.split()
        try:
            if words[0] == b"watch":
                groups[int(words[1])] = float(words[2])
            elif words[0] == b"forget":
                groups.pop(int(words[1]), None)
        except (IndexError, ValueError):
            continue
    stop_all(groups)
    return 0


if __name__ == "__main__":
    sys.exit(main())
