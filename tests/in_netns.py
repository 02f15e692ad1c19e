"""Run a module inside a network namespace: `python -m tests.in_netns NS MODULE ARGS...`
joins /run/netns/NS (setns, as `ip netns exec` does) and execs `python -m MODULE ARGS`,
so that a ServiceGroup can start a service "on another machine" and still own it."""

from __future__ import annotations

import ctypes
import os
import sys

CLONE_NEWNET = 0x40000000


def main() -> None:
    namespace, module, *args = sys.argv[1:]
    libc = ctypes.CDLL(None, use_errno=True)
    fd = os.open(f"/run/netns/{namespace}", os.O_RDONLY)
    if libc.setns(fd, CLONE_NEWNET) != 0:
        raise SystemExit(f"setns {namespace}: {os.strerror(ctypes.get_errno())}")
    os.close(fd)
    os.execv(sys.executable, [sys.executable, "-m", module, *args])


if __name__ == "__main__":
    main()
