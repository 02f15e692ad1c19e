"""A process for tests/test_parent_death_e2e.py: a "service" that ignores SIGTERM and
SIGINT and has a child of its own (in its process group) that ignores them too, as a
service stuck in a native call or one that starts a helper would. It writes
"<its pid> <its child's pid>" to the file named by its argument, then waits forever;
each SIGTERM or SIGINT it gets (and ignores) it notes in "<that file>.signals" with the
sender's pid, one a line, so that the test sees who asked before the guardian killed (the
kernel sends one too, from PR_SET_PDEATHSIG, when the parent dies)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

IGNORE = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(600)"


def main() -> None:
    asks = {signal.SIGTERM, signal.SIGINT}
    signal.pthread_sigmask(signal.SIG_BLOCK, asks)  # taken below, with their senders
    child = subprocess.Popen([sys.executable, "-c", IGNORE])
    time.sleep(0.5)  # the child has set its handler
    with open(sys.argv[1], "w") as f:
        f.write(f"{os.getpid()} {child.pid}\n")
    while True:  # note who asked, and carry on, as a stuck service would
        info = signal.sigwaitinfo(asks)
        with open(sys.argv[1] + ".signals", "a") as f:
            f.write(f"{signal.Signals(info.si_signo).name} {info.si_pid}\n")


if __name__ == "__main__":
    main()
