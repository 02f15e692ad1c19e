"""Where trials run (handover.pool): local worker processes that yield every record and
stop starting trials when told, the code fingerprint a Ray cluster is checked against,
and a Ray address that cannot be reached refused at once, by name."""

from __future__ import annotations

import os
import shutil
import time

import pytest

from handover.pool import ROOT, LocalPool, code_fingerprint, make_pool


def slow_square(x: int) -> dict:
    time.sleep(0.05)
    return {"x": x, "square": x * x, "pid": os.getpid()}


@pytest.mark.parametrize("workers", [1, 2])
def test_a_local_pool_yields_every_record(workers):
    records = list(LocalPool(workers).run(slow_square, range(8)))
    assert sorted(r["square"] for r in records) == [x * x for x in range(8)]
    pids = {r["pid"] for r in records}
    assert (pids == {os.getpid()}) if workers == 1 else (os.getpid() not in pids)


def slow_job(x: int) -> dict:
    time.sleep(0.2)
    return {"x": x}


@pytest.mark.parametrize("workers", [1, 2])
def test_a_local_pool_starts_no_trial_after_it_is_told_to_stop(workers):
    seen: list[dict] = []
    for record in LocalPool(workers).run(slow_job, range(20), stop=lambda: len(seen) >= 1):
        seen.append(record)
    if workers == 1:
        assert len(seen) == 1
    else:  # those running or queued to a worker finish; the other 20 - 2 x 2 never start
        assert 1 <= len(seen) < 10, len(seen)


def test_the_fingerprint_follows_the_sources_and_configs(tmp_path):
    for top in ("handover", "services", "shared", "configs"):
        shutil.copytree(ROOT / top, tmp_path / top,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    same = code_fingerprint(tmp_path)
    assert same == code_fingerprint(ROOT)
    profile = tmp_path / "configs" / "profiles" / "authoritative.toml"
    profile.write_text(profile.read_text() + "\n# a comment\n")
    assert code_fingerprint(tmp_path) != same


@pytest.mark.parametrize("address, named", [
    ("nohost", "expected HOST:PORT"),
    ("127.0.0.1:1", "no Ray head at 127.0.0.1:1"),
])
def test_an_address_without_a_ray_head_is_refused_at_once(address, named):
    t0 = time.monotonic()
    with pytest.raises(ConnectionError, match=named):
        make_pool(2, address)
    assert time.monotonic() - t0 < 10


def test_without_an_address_the_pool_is_local():
    assert make_pool(3).describe() == "3 local worker process(es)"
