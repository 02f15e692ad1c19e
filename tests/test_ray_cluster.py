"""Trials on a Ray cluster: a local two-CPU cluster started by the test (on loopback, with
Ray's token authentication; no Zenoh, so in the unit suite), `handover bench --quick
--ray` giving the same trials as the process pool, `handover tune --ray` running a study
on it, and a driver whose code differs from the cluster's refused."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time

import pytest

from handover.procs import REPO_ROOT
from tests.cell import HANG_GUARD_S, free_port

# One cluster for the module, and the quick bench's local run (conftest.quick_bench) beside
# it: its tests on one xdist worker (scripts/test: loadgroup).
pytestmark = [pytest.mark.xdist_group("quick_bench"), pytest.mark.full]

COMPARED = ("success", "failure", "t_a", "e_d", "e_theta", "reflex", "transitions",
            "peak_rel_speed_near_still_hand", "peak_kinetic_energy_near_hand")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A Ray head with 2 CPUs on 127.0.0.1, its token in a file only this test knows."""
    ray = shutil.which("ray", path=os.path.dirname(sys.executable))
    assert ray, "Ray's command line is missing: scripts/setup installs it (the dev extra)"
    home = tmp_path_factory.mktemp("ray")
    token = home / "token"
    token.write_text(secrets.token_hex(32))
    env = dict(os.environ, RAY_AUTH_TOKEN_PATH=str(token), RAY_AUTH_MODE="token")
    port = free_port()
    head = subprocess.Popen(
        [ray, "start", "--head", "--block", "--num-cpus", "2", "--port", str(port),
         "--node-ip-address", "127.0.0.1", "--include-dashboard=false",
         "--disable-usage-stats"], env=env, cwd=home, start_new_session=True,
        stdout=subprocess.DEVNULL, stderr=open(home / "head.log", "w"))
    address = f"127.0.0.1:{port}"
    deadline = time.monotonic() + HANG_GUARD_S
    while subprocess.run([ray, "status", "--address", address], env=env,
                         capture_output=True).returncode != 0:
        assert head.poll() is None, (home / "head.log").read_text()[-2000:]
        assert time.monotonic() < deadline, f"the Ray head did not come up in {HANG_GUARD_S} s"
        time.sleep(1)
    yield address, env
    os.killpg(head.pid, signal.SIGTERM)
    try:
        head.wait(timeout=5)
    except subprocess.TimeoutExpired:
        os.killpg(head.pid, signal.SIGKILL)


def handover(env, *args, cwd=REPO_ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "handover", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=HANG_GUARD_S)


def _trials(path):
    return {(r["experiment"], r["controller"], r["object"], r["motion"], r["seed"]): r
            for r in json.loads(path.read_text())}


def test_the_quick_bench_on_ray_gives_the_process_pools_trials(cluster, quick_bench, tmp_path):
    address, env = cluster
    on_ray = handover(env, "bench", "--quick", "--ray", address, "--out", str(tmp_path))
    assert on_ray.returncode == 0, on_ray.stderr
    assert f"36 trials on Ray cluster {address} (2 CPUs)" in on_ray.stderr
    local_out, local = quick_bench  # the same trials on 2 local worker processes
    assert local.returncode == 0, local.stderr
    ray_trials, local_trials = _trials(tmp_path / "trials.json"), _trials(local_out / "trials.json")
    assert len(ray_trials) == 36 and ray_trials.keys() == local_trials.keys()
    for key, r in ray_trials.items():
        for field in COMPARED:
            assert r[field] == local_trials[key][field], (key, field)
    assert json.loads((tmp_path / "meta.json").read_text())["pool"].startswith("Ray")
    assert json.loads((local_out / "meta.json").read_text())["pool"] == "2 local worker process(es)"


def test_a_study_runs_its_sets_on_ray(cluster, tmp_path):
    address, env = cluster
    done = handover(env, "tune", "--space", "authoritative", "--sets", "2", "--seeds", "1",
                    "--cell", "I:spoon:translation", "--no-held-out", "--arming-seeds", "2",
                    "--ray", address, "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    assert "on Ray cluster" in done.stdout
    assert ("arming: the profile's own values are refused at 0 of 2 Experiment II starts"
            in done.stdout)
    sets = [line for line in done.stdout.splitlines() if line.startswith("set ")]
    assert len(sets) == 2 and "1/1 succeeded" in sets[0]  # the profile's own set first


def test_a_driver_with_other_code_than_the_cluster_is_refused(cluster, tmp_path):
    address, env = cluster
    copy = tmp_path / "checkout"
    for top in ("handover", "services", "shared", "configs"):
        shutil.copytree(REPO_ROOT / top, copy / top,
                        ignore=shutil.ignore_patterns("__pycache__"))
    profile = copy / "configs" / "profiles" / "authoritative.toml"
    profile.write_text(profile.read_text() + "\n# another commit's profile\n")
    # The driver imports the copy; the cluster's workers, which Ray gives the driver's
    # working directory (an empty one here) and their own environment, import this
    # checkout: as a node with another commit installed would.
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = dict(env, PYTHONPATH=str(copy))
    done = handover(env, "bench", "--quick", "--ray", address, "--out", str(tmp_path / "o"),
                    cwd=elsewhere)
    assert done.returncode == 2
    assert "run other code than this checkout" in done.stderr
    assert not (tmp_path / "o" / "trials.jsonl").exists()
