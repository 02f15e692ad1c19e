"""`handover replay` of a shipped capture, twice, every service its own process over Zenoh
in lockstep: the same outcome, and the controller's torque commands identical tick for
tick (the lockstep design makes them so: the same datagrams reach the bridge at the same
tick, and every service answers each tick from the same inputs)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rc

from handover.demo import run_handover
from handover.procs import REPO_ROOT
from services.recorder import layout as L
from shared.capture import read_capture

pytestmark = pytest.mark.e2e

CAPTURE = REPO_ROOT / "captures" / "cardboard_box-translation.hcap"


def torque_rows(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(sim times, commanded torque / limit) of every torque command, in time order."""
    times, values = [], []
    for chunk in rc.RrdReader(path).stream():
        if chunk.entity_path == L.TORQUE_RATIO and not chunk.is_static:
            batch = chunk.to_record_batch()
            times.append(batch.column("sim_time").cast("int64").to_numpy())
            values += batch.column("Scalars:scalars").to_pylist()
    t = np.concatenate(times)
    order = np.argsort(t, kind="stable")
    return t[order], np.array(values)[order]


def test_a_capture_replayed_twice_gives_the_same_handover(tmp_path):
    obj = read_capture(CAPTURE).object
    runs = []
    for i in range(2):
        r = run_handover(obj, "replay", 0, "authoritative", tmp_path / f"run{i}", 180.0,
                         record=True, replay=CAPTURE)
        runs.append(r)
    a, b = runs
    assert a["success"] and b["success"], runs
    assert a["t_a_s"] == b["t_a_s"]
    (ta, va), (tb, vb) = (torque_rows(Path(r["recording"])) for r in runs)
    n = min(len(ta), len(tb)) - 2  # the last tick or two may be in flight at the stop
    assert n > 2500
    assert np.array_equal(ta[:n], tb[:n])
    assert np.array_equal(va[:n], vb[:n])  # bit for bit


def test_a_damaged_capture_stops_the_session_with_simbots_reason(tmp_path):
    bad = tmp_path / "damaged.hcap"
    bad.write_bytes(b"junk")
    with pytest.raises(RuntimeError, match="damaged capture"):
        run_handover("cardboard_box", "replay", 0, "authoritative", tmp_path, 60.0,
                     record=False, replay=bad)
