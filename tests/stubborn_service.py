"""A process for tests/test_parent_death_e2e.py: a "service" that ignores SIGTERM and
SIGINT and has a child of its own (in its process group) that ignores them too, as a
service stuck in a native call or one that starts a helper would. It writes
"<its pid> <its child's pid>" to the file named by its argument, then waits forever."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

IGNORE = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(600)"


def main() -> None:
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, signal.SIG_IGN)
    child = subprocess.Popen([sys.executable, "-c", IGNORE])
    time.sleep(0.5)  # the child has set its handler
    with open(sys.argv[1], "w") as f:
        f.write(f"{os.getpid()} {child.pid}\n")
    while True:
        time.sleep(60)


if __name__ == "__main__":
    main()
