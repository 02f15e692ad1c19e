"""A session recorded as segments (services.recorder.segments): one .rrd per handover,
named by time, object and outcome, an index `handover view DIR` lists and selects from,
rolling segments while nothing happens, an unfinished segment that still opens; and the
3D scene at the viewer's rate while the plots keep every message."""

from __future__ import annotations

import time

import numpy as np
import pytest
import rerun as rr
import rerun.chunk as rc

from handover import view
from handover.view import summarize
from services.recorder import layout as L
from services.recorder.core import SessionRecorder
from services.recorder.layout import blueprint
from services.recorder.segments import Segments, Verdict, read_index
from shared import messages as m
from shared.catalog import load_catalog
from tests.test_recorder_core import SCALE, command, state

JOINT = f"{L.ROBOT_JOINTS}/panda_joint1"


def _make_stream(recording_id: str) -> rr.RecordingStream:
    return rr.RecordingStream("segments-test", recording_id=recording_id)


def _stream(path):
    rec = rr.RecordingStream("segments-test")
    rec.save(str(path))
    return rec


def _outcome(t: float, success: bool) -> m.HandoverOutcome:
    return m.HandoverOutcome(stamp=t, object="banana", motion="rotation", seed=1,
                             success=success, failure="" if success else "drop",
                             t_a=2.5 if success else -1.0, released=False)


def _ticks(core: SessionRecorder, first: int, n: int) -> None:
    for seq in range(first, first + n):
        core.record("joint_state", state(seq), 0.0)
        core.record("torque_command", command(seq), 0.0)


def _recording_ids(path) -> set[str]:
    return {r.recording_id for r in rc.RrdReader(path).recordings()}


def _static_entities(path) -> set[str]:
    return {c.entity_path for c in rc.RrdReader(path).stream() if c.is_static}


def test_two_handovers_make_two_segments_and_the_failed_one_is_found(tmp_path, capsys):
    directory, wall = tmp_path / "rec", time.time()
    segments = Segments(directory, _make_stream, blueprint(), rolling_s=0.0)
    core = SessionRecorder(segments.stream, "lockstep", SCALE, load_catalog(), scene_hz=0.0)
    model = segments.write_model(core.log_model)
    segments.start(wall)
    core.log_static(model=False)
    for k, success in enumerate((True, False)):
        _ticks(core, 100 * k, 50)
        assert segments.follow(core, wall + 10 * k + 5) is None  # no verdict yet
        core.record("handover_outcome", _outcome(0.1 * k + 0.05, success), 0.0)
        assert segments.follow(core, wall + 10 * k + 9) is not None
    segments.finish(core, wall + 30, Verdict("stopped"))

    entries = read_index(directory)
    assert [e.outcome for e in entries] == ["success", "failure", "stopped"]
    assert entries[0].file.endswith("-banana-success.rrd") and entries[0].t_a == "2.500"
    assert entries[1].file.endswith("-banana-failure-drop.rrd") and entries[1].t_a == ""
    # The robot's meshes once, in the session's model file, one recording with the segments.
    assert any(e.startswith("/panda/visual") for e in _static_entities(model))
    assert _recording_ids(model) == {segments.recording_id}
    for entry in entries[:2]:  # each segment its own handover's ticks
        path = directory / entry.file
        assert entry.model == model.name
        assert summarize(path)[JOINT] == 50
        assert not any(e.startswith("/panda/visual") for e in _static_entities(path))
        assert _recording_ids(path) == {segments.recording_id}
    # The failing moment marked on the story's plots, in the failed handover's segment only.
    marks = [L.FAILURE_PHASE, L.FAILURE_DISTANCE]
    assert not set(marks) & set(summarize(directory / entries[0].file))
    assert [summarize(directory / entries[1].file).get(e) for e in marks] == [1, 1]
    assert not list(directory.glob("*-recording.rrd"))  # every segment closed and named

    assert view.main([str(directory), "--list"]) == 0
    listing = capsys.readouterr().out
    assert "failure (drop)" in listing and entries[0].file in listing
    assert view.main([str(directory), "--failed", "--check"]) == 0
    shown = capsys.readouterr().out
    assert f"robot model: {model.name}" in shown and f"      50  {JOINT}" in shown
    assert "layout: layout.rbl" in shown  # the viewer's layout, opened with the segment
    # The first segment holds the moment it started.
    assert view.main([str(directory), "--at", entries[0].start[11:], "--check"]) == 0
    assert f"      50  {JOINT}" in capsys.readouterr().out


def test_a_closed_segment_is_compacted_and_keeps_every_row(tmp_path):
    """Recorded, each flush of an entity is a chunk of its own; once closed, the segment's
    chunks are merged (Rerun's compaction), every row kept."""
    directory, wall = tmp_path / "rec", time.time()
    segments = Segments(directory, _make_stream, rolling_s=0.0)
    core = SessionRecorder(segments.start(wall), "lockstep", SCALE, load_catalog(),
                           scene_hz=0.0)
    core.log_static(model=False)
    for k in range(10):  # ten flushes, as ten seconds of a session would have
        _ticks(core, 10 * k, 10)
        core.flush()
    core.record("handover_outcome", _outcome(0.2, True), 0.0)
    closed = segments.follow(core, wall + 5)
    assert summarize(closed)[JOINT] == 100 and summarize(closed)[L.TORQUE_APPLIED] == 100
    chunks = [c for c in rc.RrdReader(closed).stream()
              if c.entity_path == L.TORQUE_APPLIED and not c.is_static]
    assert len(chunks) == 1
    assert _recording_ids(closed) == {segments.recording_id}
    assert not list(directory.glob("*.partial"))
    assert [p.name for p in directory.glob("*-recording.rrd")] == [segments.path.name]  # next


# An unfinished segment has no footer: Rerun's reader says so and scans the whole file.
@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_a_quiet_session_rolls_and_a_stopped_recorder_leaves_a_segment_that_opens(tmp_path):
    directory, wall = tmp_path / "rec", time.time()
    segments = Segments(directory, _make_stream, rolling_s=60.0)
    core = SessionRecorder(segments.start(wall), "lockstep", SCALE, load_catalog(),
                           scene_hz=0.0)
    core.log_static()
    _ticks(core, 0, 20)
    assert segments.follow(core, wall + 30) is None
    assert segments.follow(core, wall + 61) is not None  # a minute and no handover ended
    _ticks(core, 20, 20)
    core.flush()
    segments.stream.flush()  # the recorder's once-a-second flush; then it is killed
    entries = read_index(directory)
    assert [e.outcome for e in entries] == ["idle", "unfinished"]
    assert summarize(directory / entries[1].file)[JOINT] == 20
    assert view.main([str(directory), "--last", "--check"]) == 0


def test_the_scene_is_kept_at_the_viewers_rate_and_the_plots_at_full_rate(tmp_path):
    rows = {}
    for scene_hz in (60.0, 0.0):
        out = tmp_path / f"scene-{scene_hz}.rrd"
        rec = _stream(out)
        core = SessionRecorder(rec, "lockstep", SCALE, load_catalog(), scene_hz=scene_hz)
        core.log_static()
        _ticks(core, 0, 1000)  # one second of 1 kHz ticks
        core.flush()
        rec.flush()
        rec.disconnect()
        rows[scene_hz] = summarize(out)
    assert rows[60.0][JOINT] == 60
    assert rows[0.0][JOINT] == 1000
    assert rows[60.0][L.TORQUE_RATIO] == rows[0.0][L.TORQUE_RATIO] == 1000


def test_a_time_of_day_selects_the_segments_that_hold_it():
    from services.recorder.segments import Entry, covering

    def entry(start: str, end: str) -> Entry:
        return Entry(start, end, f"{start}.rrd", "banana", "", "success", "", "")

    entries = [entry("2026-12-23T14:30:00", "2026-12-23T14:31:10"),
               entry("2026-12-24T14:31:10", "2026-12-24T14:33:00"),
               entry("2026-12-24T23:59:00", "2026-12-25T00:01:00")]
    assert covering(entries, "14:32") == [entries[1]]
    assert covering(entries, "14:30:30") == [entries[0]]
    assert covering(entries, "00:00") == [entries[2]]
    assert covering(entries, "2026-12-23T14:31") == [entries[0]]
    assert covering(entries, "15:00") == []


def test_a_step_series_keeps_every_ticks_value_in_a_few_rows(tmp_path):
    """alpha held, ramped, held: every tick's value is the last row's at or before it, and
    the plot's lines between the rows (what the viewer draws) pass through every tick's."""
    alphas = [0.1] * 300 + [0.1 - 0.001 * k for k in range(100)] + [0.0] * 600
    out = tmp_path / "steps.rrd"
    rec = _stream(out)
    core = SessionRecorder(rec, "lockstep", SCALE, load_catalog())
    core.log_static()
    for k, alpha in enumerate(alphas):
        core.record("alpha", m.Alpha(stamp=k * 0.001, alpha=alpha), 0.0)
        if k % 250 == 249:
            core.flush()
    core.flush()
    rec.flush()
    rec.disconnect()
    times, values = [], []
    for chunk in rc.RrdReader(out).stream():
        if chunk.entity_path == L.ALPHA_COMMANDED and not chunk.is_static:
            batch = chunk.to_record_batch()
            times += list(batch.column("sim_time").cast("int64").to_numpy())
            values += [v[0] for v in batch.column("Scalars:scalars").to_pylist()]
    order = sorted(range(len(times)), key=times.__getitem__)
    times, values = [times[i] for i in order], [values[i] for i in order]
    assert len(times) < 120  # the ramp's 100 ticks, its ends, and a row a flush
    rebuilt, i = [], 0
    for k in range(len(alphas)):
        while i + 1 < len(times) and times[i + 1] <= round(k * 1e6):
            i += 1
        rebuilt.append(values[i])
    assert rebuilt == alphas
    ticks = [round(k * 1e6) for k in range(len(alphas))]
    assert np.allclose(np.interp(ticks, times, values), alphas, rtol=0.0, atol=1e-12)
    assert times[-1] == round((len(alphas) - 1) * 1e6)  # the plot reaches the last tick


def test_a_replay_is_recorded_on_its_captures_wall_clock_too(tmp_path):
    """Lockstep with a wall origin (a replay of a capture taken in realtime): every row on
    sim_time and on wall_time = origin + sim time, as the session's own recording is."""
    origin = 1_766_500_000.25
    out = tmp_path / "replay.rrd"
    rec = _stream(out)
    core = SessionRecorder(rec, "lockstep", SCALE, load_catalog(), scene_hz=0.0,
                           wall_origin=origin)
    core.log_static()
    _ticks(core, 0, 5)
    core.flush()
    rec.flush()
    rec.disconnect()
    for chunk in rc.RrdReader(out).stream():
        if chunk.entity_path == L.TORQUE_APPLIED and not chunk.is_static:
            batch = chunk.to_record_batch()
            sim = batch.column("sim_time").cast("int64").to_numpy()
            wall = batch.column("wall_time").cast("int64").to_numpy()
    assert list(sim) == [k * 1_000_000 for k in range(5)]
    assert np.all(np.abs(wall - sim - origin * 1e9) < 1000)  # to the microsecond (float64)


def _phase(t: float, phase: str) -> m.GripperModuleState:
    return m.GripperModuleState(stamp=t, phase=phase, alpha=0.0, hand_speed=0.0,
                                hand_tracked=True, max_pair_distance=0.01, has_target=True,
                                reason="test", rotation_error=0.0, request="")


def test_a_real_cells_handover_ends_when_the_module_lets_go_of_what_it_grasped(tmp_path):
    """No judge on a real cell (no HandoverOutcome): the module's leaving "grasped" ends
    the handover's segment; with a judge, only its verdict does."""
    for judged in (False, True):
        rec = _stream(tmp_path / f"real-{judged}.rrd")
        core = SessionRecorder(rec, "realtime", SCALE, load_catalog())
        if judged:
            core.record("handover_outcome", _outcome(0.5, True), 0.0)
            assert core.take_verdict().outcome == "success"
        for k, phase in enumerate(("approach", "active", "closing", "grasped", "grasped")):
            core.record("gripper_module_state", _phase(1.0 + k, phase), 0.0)
            assert core.take_verdict() is None
        core.record("gripper_module_state", _phase(7.0, "approach"), 0.0)
        verdict = core.take_verdict()
        assert (verdict is None) if judged else (verdict.outcome == "grasped")
        rec.disconnect()
