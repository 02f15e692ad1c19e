"""simbot's `--wait-for` in realtime: its 1 kHz loop, and with it a simulated person and
headset, starts only once the named services are alive, as in lockstep. A realtime
session's recording then holds its first hand frames (the cells pass the recorder), and
the reach cell's realtime runs wait for their scripted target."""

from __future__ import annotations

import threading
import time

import pytest

from handover.procs import wait_until
from shared import messages as m
from tests.cell import cell

pytestmark = pytest.mark.e2e

QUIET_S = 2.0  # how long the test listens before the awaited service appears


def test_a_realtime_simbot_starts_its_clock_when_the_awaited_service_appears(tmp_path):
    seqs: list[int] = []
    lock = threading.Lock()

    def on_state(sample):
        state = m.JointState.decode(sample.payload.to_bytes())
        with lock:
            seqs.append(state.seq)

    with cell("realtime", tmp_path, simbot_args=("--wait-for", "reach")) \
            as (session, topics, group):
        sub = session.declare_subscriber(topics.joint_state, on_state)
        time.sleep(QUIET_S)  # the controller is up by now: only "reach" is missing
        group.check_alive()
        with lock:
            assert not seqs, f"simbot ran {len(seqs)} ticks before reach was alive"
        token = session.liveliness().declare_token(topics.alive("reach"))
        assert wait_until(lambda: len(seqs) > 200, 10.0), "the loop never started"
        token.undeclare()
        sub.undeclare()
    with lock:
        # The clock started at the token: the first states this process heard are the
        # loop's first ticks, not ones a second or two into a loop that ran already.
        assert min(seqs) < 200, min(seqs)
