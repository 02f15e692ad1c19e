"""`handover replay` of a shipped capture, twice, every service its own process over Zenoh
in lockstep: the same outcome, and the controller's torque commands identical tick for
tick (the lockstep design makes them so: the same datagrams reach the bridge at the same
tick, and every service answers each tick from the same inputs); a capture taken in a
realtime session replays on that session's wall clock, its hand where the session's was."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rc

from handover.demo import run_handover
from handover.procs import REPO_ROOT
from services.recorder import layout as L
from services.recorder.rows import SCENE_HZ
from shared.capture import read_capture

pytestmark = pytest.mark.e2e

CAPTURE = REPO_ROOT / "captures" / "cardboard_box-translation.hcap"
# A realtime session's first hand frames may meet a start-up stall of either session's
# services; a replay off by its own start-up would be seconds off, not this.
START_UP_S = 0.25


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


def wall_times(path: Path, entity: str) -> np.ndarray:
    """The wall_time (epoch s) of every row of `entity`, sorted."""
    out = [chunk.to_record_batch().column("wall_time").cast("int64").to_numpy() * 1e-9
           for chunk in rc.RrdReader(path).stream()
           if chunk.entity_path == entity and not chunk.is_static]
    return np.sort(np.concatenate(out))


def test_a_realtime_capture_replays_on_its_sessions_wall_clock(tmp_path):
    """`handover view` of a replay beside the session it was captured in shows the same
    hand at the same moments: every hand skeleton the replay drew is within one scene
    frame of one the session drew at the same wall time (a replay off by its start-up, or
    on the simulation's clock, would be seconds or decades away)."""
    live = run_handover("cardboard_box", "translation", 1, "authoritative", tmp_path / "live",
                        180.0, timing="realtime", record=True, capture=True)
    assert live["success"], live
    capture = read_capture(live["capture"])
    assert capture.clock == "wall" and capture.started is not None
    replay = run_handover(capture.object, "replay", 0, "authoritative", tmp_path / "replay",
                          180.0, record=True, replay=Path(live["capture"]),
                          wall_origin=capture.started)
    assert replay["success"], replay
    seen = wall_times(Path(live["recording"]), L.SKELETON_JOINTS)
    replayed = wall_times(Path(replay["recording"]), L.SKELETON_JOINTS)
    assert len(replayed) > 30
    after = np.clip(np.searchsorted(seen, replayed), 1, len(seen) - 1)
    off = np.minimum(abs(seen[after - 1] - replayed), abs(seen[after] - replayed))
    # (measured: median 0.3 ms, the largest 18 ms, where the two scenes' rates kept
    # different frames of the 72 Hz stream; on the VM's slow phase a median of 2.7 ms,
    # the largest 11 ms: the replay's sleeps wake late. A replay off by its start-up or on
    # another clock is seconds away; one late by a steady 5 ms or more fails the median.)
    settled = replayed >= replayed[0] + START_UP_S
    assert np.median(off) < 0.005 and off[settled].max() < 1.0 / SCENE_HZ, off
    # The first rows within START_UP_S (measured 2026-12-24: 10 ms, twice, the two
    # recorders' 30 Hz samplers a frame of the 72 Hz stream apart; once in a full-suite
    # rehearsal of 2026-12-25, the first three 128, 82 and 55 ms apart, not seen again
    # in 10 runs, two of them with both cores busy beside it).
    assert off[~settled].max() < START_UP_S and abs(replayed[0] - seen[0]) < START_UP_S, off
