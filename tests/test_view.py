"""`handover view`: refuses what is not a recording, naming why, and --check reads one back."""

from __future__ import annotations

import rerun as rr

from handover.view import check_file, main


def test_what_is_not_a_recording_is_refused_with_its_reason(tmp_path, capsys):
    assert "no such file" in check_file(tmp_path / "missing.rrd")
    (tmp_path / "notes.txt").write_text("hello")
    assert "not a Rerun recording (.rrd)" in check_file(tmp_path / "notes.txt")
    (tmp_path / "fake.rrd").write_bytes(b"PK\x03\x04zip")
    assert "starts with" in check_file(tmp_path / "fake.rrd")
    assert main([str(tmp_path / "fake.rrd")]) == 2
    assert "not a Rerun recording" in capsys.readouterr().err


def test_check_prints_every_entity_and_its_rows(tmp_path, capsys):
    path = tmp_path / "s.rrd"
    rec = rr.RecordingStream("test")
    rec.save(str(path))
    for i in range(5):
        rec.set_time("sim_time", duration=i * 0.001)
        rec.log("/plots/x", rr.Scalars(float(i)))
    rec.flush()
    rec.disconnect()
    assert check_file(path) is None
    assert main([str(path), "--check"]) == 0
    assert "       5  /plots/x" in capsys.readouterr().out
