"""The guardian's stop (handover/guardian.py): each process group is asked with SIGTERM
first, and only what is still alive when its grace ends gets SIGKILL. Real processes: a
service that ignores SIGTERM (tests/stubborn_service.py notes who asked)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

from handover.guardian import members, stop_all
from handover.procs import REPO_ROOT, wait_until


def start_stubborn(tmp_path) -> tuple[subprocess.Popen, list[int]]:
    pids = tmp_path / "pids"
    proc = subprocess.Popen([sys.executable, "-m", "tests.stubborn_service", str(pids)],
                            cwd=REPO_ROOT, start_new_session=True)
    assert wait_until(lambda: pids.exists() and pids.read_text().endswith("\n"), 30.0,
                      poll_s=0.05)
    return proc, [int(p) for p in pids.read_text().split()]


def test_a_group_that_ignores_sigterm_is_asked_first_and_killed_when_its_grace_ends(tmp_path):
    proc, (service, child) = start_stubborn(tmp_path)
    try:
        started = time.monotonic()
        stop_all({service: 1.0})  # the service leads its own group, its child in it
        took = time.monotonic() - started
        proc.wait(timeout=5)
        asked = (tmp_path / "pids.signals").read_text().split()
        assert asked[:2] == ["SIGTERM", str(os.getpid())]  # asked, by us, before the kill
        assert 1.0 <= took < 2.0
        assert wait_until(lambda: not members(service), 5.0, poll_s=0.05)
        assert child  # the child went with its group (members() saw none left)
    finally:
        if proc.poll() is None:
            proc.kill()


def test_a_group_that_stops_on_sigterm_is_not_waited_for(tmp_path):
    quick = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"],
                             start_new_session=True)
    started = time.monotonic()
    stop_all({quick.pid: 5.0})
    assert quick.wait(timeout=5) == -15  # ended by the SIGTERM, not killed
    assert time.monotonic() - started < 1.0
