"""Ten minutes of realtime handovers in one cell, with a fault in most of them, each with
the outcome a user needs (docs/reliability.md has the figures):

- none: the plain handover, the baseline;
- tracking lost for 1 s (the headset's datagrams dropped) then back: it completes;
- the bridge killed during the approach: the arm comes to rest below 1 cm/s within 0.5 s
  and touches no one; the bridge started again rejoins (nothing else restarted) and the
  handover completes;
- the gripper module killed during the approach, then started again: it completes;
- a subscriber too slow for the 1 kHz stream: the loop never stops, it completes;
- a byte-level fuzzer on the bridge's port and on every topic of the cell, and a stranger
  with valid unpaired frames: no service dies, every bad input is counted, it completes.

Over the whole session: every handover succeeds, the recorder writes a segment per
handover whose files hold every joint state it took, it missed (on its 1 kHz streams) at
most 0.5 % as many messages, its memory grows by less than 20 MB, and no other service's
by more than 400 MB (no missed tick, and flat memory for every service, are not met yet:
docs/reliability.md).
HANDOVER_SOAK_SECONDS shortens the session (default 600) for a quick look.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from pathlib import Path

import pytest

from handover.procs import wait_until
from services.recorder import layout as L
from shared.pairing import Sealer, preshared_pair
from tests.disturbances import Fuzzer, Stranger
from tests.live_cell import LiveCell

pytestmark = pytest.mark.e2e

SOAK_S = float(os.environ.get("HANDOVER_SOAK_SECONDS", "600"))
# simbot's loop at normal priority: on two cores a SCHED_FIFO loop leaves one core to the
# router's own threads, the gripper module, the bridge, two recorders and the test, and
# the hand targets then wait on the router (measured: handovers time out). A robot PC
# with more cores runs it under SCHED_FIFO (`handover run`'s --rt-priority 80).
SOAK_RT_PRIORITY = int(os.environ.get("HANDOVER_SOAK_RT_PRIORITY", "0"))
SCHEDULE = ("none", "tracking_lost", "bridge_killed", "fuzz", "gripper_killed", "stranger",
            "slow_subscriber", "none", "fuzz", "tracking_lost")
HANDOVER_TIMEOUT_S = 40.0
REST_SPEED_M_S = 0.01
REST_WITHIN_S = 0.5
MOVING_M_S = 0.03  # the approach is under way
STALL_FACTOR, STALL_ALLOWANCE = 10, 150  # against the plain handovers' median
# Measured on the 2-core VM (docs/reliability.md): the recorder loses under 0.1 % of the
# joint states when it falls 16 messages behind; no loss is not met yet, nor flat memory
# for the other services, so their bound catches a regression, not a leak.
MEMORY_GROWTH_MB = 400.0
# The recorder's memory, flat since it writes a segment per handover (docs/reliability.md).
RECORDER_GROWTH_MB = 20.0
MAX_MISSING_SHARE = 0.005


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


class Soak:
    def __init__(self, cell: LiveCell, fuzz_sealer: Sealer) -> None:
        self.cell, self.obs = cell, cell.observer
        self.fuzz_sealer = fuzz_sealer
        self.rows: list[dict] = []
        self.inputs: dict[str, int] = {}
        self.memory: dict[str, list[tuple[float, float]]] = {}

    def sample_memory(self) -> None:
        for name, proc in self.cell.procs.items():
            if proc.alive():
                mb = rss_mb(proc.pid)
                if mb is not None:
                    self.memory.setdefault(f"{name}:{proc.pid}", []).append(
                        (time.monotonic(), mb))

    def wait_approach(self, k: int) -> float:
        """Until the arm moves toward the hand in handover k; the time it did."""
        def started() -> bool:
            self.cell.check_alive()
            return self.obs.codes("simbot").count("handover_next") >= k
        assert wait_until(started, 20.0, 0.01), f"handover {k} never started"
        begun = time.monotonic() + 0.2  # after the arm's jump back to its start

        def moving() -> bool:
            self.cell.check_alive()
            speeds = self.obs.gripper_speeds(max(begun, time.monotonic() - 0.1))
            return bool(speeds) and speeds[-1][1] > MOVING_M_S
        assert wait_until(moving, 20.0, 0.01), f"the arm never started approach {k}"
        return time.monotonic()

    def run_one(self, k: int, fault: str) -> dict:
        stalls = self.obs.counter("simbot", "stalls")
        row = {"handover": k, "fault": fault}
        self.wait_approach(k)
        extra = getattr(self, f"fault_{fault}")(row)
        assert self.obs.wait_outcomes(k + 1, HANDOVER_TIMEOUT_S, self.cell), \
            f"handover {k} ({fault}): no verdict"
        if extra is not None:
            extra()
        outcome = self.obs.outcomes[k]
        row.update(success=outcome.success, failure=outcome.failure, t_a=outcome.t_a,
                   stalls=self.obs.counter("simbot", "stalls") - stalls)
        self.sample_memory()
        return row

    # --- the faults -----------------------------------------------------------------

    def fault_none(self, row: dict):
        return None

    def fault_tracking_lost(self, row: dict):
        t_lost = time.monotonic()
        self.cell.lose_headset(1.0)
        assert wait_until(lambda: self.obs.untracked_since(t_lost), 1.0), \
            "the bridge did not report the lost hand"
        t_reported = time.monotonic()
        row["lost_s"] = 1.0
        time.sleep(max(0.0, t_lost + 1.0 - time.monotonic()))
        # While the hand is lost, the module neither activates nor closes on it.
        acted = [c for c in self.obs.codes_between(t_reported, t_lost + 1.0)
                 if c in ("gripper:to_active", "gripper:to_closing")]
        assert not acted, f"the gripper module acted on a lost hand: {acted}"
        return None

    def fault_bridge_killed(self, row: dict):
        t_kill = time.monotonic()
        self.cell.kill("bridge")
        time.sleep(REST_WITHIN_S + 0.5)
        speeds = self.obs.gripper_speeds(t_kill - 0.1)
        after = [v for t, v in speeds if t >= t_kill + REST_WITHIN_S]
        assert after, "no diagnostics from the controller after the bridge died"
        row["speed_at_kill_m_s"] = max((v for t, v in speeds if t <= t_kill + 0.05),
                                       default=None)
        row["speed_after_0.5s_max_m_s"] = max(after)
        assert max(after) < REST_SPEED_M_S, \
            f"the arm still moves {max(after) * 100:.1f} cm/s 0.5 s after the bridge died"
        assert self.obs.outcome_count() == row["handover"], "a verdict while braked"
        self.cell.restart("bridge")  # rejoins: nothing else restarted
        return None

    def fault_gripper_killed(self, row: dict):
        self.cell.kill("gripper")
        time.sleep(1.0)
        assert self.obs.outcome_count() == row["handover"], "a verdict without the module"
        self.cell.restart("gripper")
        return None

    def fault_slow_subscriber(self, row: dict):
        slow = self.cell.group.start("slow_subscriber", "tests.slow_subscriber",
                                     [self.cell.bus.prefix, self.cell.endpoint],
                                     self.cell.log_dir)

        def stop() -> None:
            slow.stop()
            self.cell.group.services.remove(slow)
        return stop

    def fault_fuzz(self, row: dict):
        fuzzer = Fuzzer(self.cell.session, self.cell.topics, self.cell.udp,
                        self.fuzz_sealer, seed=row["handover"])
        fuzzer.start()

        def stop() -> None:
            for kind, n in fuzzer.stop().items():
                self.inputs[kind] = self.inputs.get(kind, 0) + n
        return stop

    def fault_stranger(self, row: dict):
        stranger = Stranger(self.cell.udp)
        unpaired = self.obs.counter("headset_bridge", "rejected.unpaired")
        t_start = time.monotonic()
        stranger.start()

        def stop() -> None:
            sent = stranger.stop()
            for kind, n in sent.items():
                self.inputs[kind] = self.inputs.get(kind, 0) + n
            # The stranger never becomes the target: no headset is paired or listened to
            # while it sends, and its frames are refused as unpaired (counted once the
            # next health report is in).
            events = self.obs.codes_between(t_start, time.monotonic())
            assert "headset_bridge:headset_paired" not in events, events
            assert wait_until(lambda: self.obs.counter("headset_bridge", "rejected.unpaired")
                              - unpaired >= 0.95 * sent["valid_unsealed_frames"], 3.0), \
                "the stranger's frames were not all refused"
        return stop


def memory_growth(samples: list[tuple[float, float]], t0: float, t1: float) -> float | None:
    """MB from the median of the first third to that of the last third of one process's
    samples after its warm-up: over the soak for a service that ran throughout, over its
    own life for one restarted during it (the bridge, the gripper module). None with too
    few samples to tell."""
    if not samples:
        return None
    start, end = max(samples[0][0], t0), min(samples[-1][0], t1)
    later = [mb for t, mb in samples if t >= start + 0.2 * (end - start)]
    if len(later) < 6:
        return None
    third = len(later) // 3
    return statistics.median(later[-third:]) - statistics.median(later[:third])


def test_ten_minutes_of_handovers_with_faults_lose_nothing(tmp_path):
    # The fuzzer is a second paired headset: its sealed garbage reaches the decoder.
    fuzz_key = preshared_pair(tmp_path / "pairing.json", tmp_path / "fuzz.key", "fuzzer")
    cell = LiveCell(tmp_path, handovers=100_000, record=True, relay=True,
                    rt_priority=SOAK_RT_PRIORITY)
    with cell:
        soak = Soak(cell, Sealer(fuzz_key))
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < SOAK_S - 15:
            soak.rows.append(soak.run_one(k, SCHEDULE[k % len(SCHEDULE)]))
            k += 1
        t1 = time.monotonic()
        soak.sample_memory()
        time.sleep(1.5)  # the last health reports
        health = dict(cell.observer.health)
    # The cell has stopped (the recorder last, after writing what it held).
    rows = soak.rows
    report = {"seconds": round(t1 - t0), "handovers": len(rows),
              "faults": {f: sum(r["fault"] == f for r in rows) for f in set(SCHEDULE)},
              "inputs": soak.inputs, "health": health, "rows": rows,
              "memory_growth_mb": {name: memory_growth(s, t0, t1)
                                   for name, s in soak.memory.items()},
              "memory_mb": {name: [(round(t - t0), round(mb, 1)) for t, mb in s]
                            for name, s in soak.memory.items()}}
    (tmp_path / "soak.json").write_text(json.dumps(report, indent=1, default=str))
    print(json.dumps({k: v for k, v in report.items()
                      if k not in ("rows", "health", "memory_mb")}, indent=1))
    failed = [r for r in rows if not r["success"]]
    assert not failed, f"{len(failed)} of {len(rows)} handovers failed: {failed[:5]}"
    assert len(rows) >= SOAK_S / 10
    # The 1 kHz loop never stops for a slow subscriber: the median of its 5 ms gaps in
    # those handovers stays within STALL_FACTOR times a plain handover's median, plus
    # STALL_ALLOWANCE (this VM at normal priority has tens; a loop held by a subscriber
    # has thousands, and no verdict).
    plain = statistics.median(r["stalls"] for r in rows if r["fault"] == "none")
    hit = [r["stalls"] for r in rows if r["fault"] == "slow_subscriber"]
    assert not hit or statistics.median(hit) <= STALL_FACTOR * plain + STALL_ALLOWANCE, \
        (hit, plain)
    # Every bad input counted: by the bridge (its port) and by the cell's subscribers.
    bridge = health["headset_bridge"]
    udp_bad = soak.inputs.get("udp_garbage", 0) + soak.inputs.get("udp_sealed_mangled", 0)
    refused = sum(v for name, v in bridge.items() if name.startswith("rejected."))
    # (A datagram the kernel drops while the bridge is behind is never seen to be counted.)
    assert refused >= 0.95 * (udp_bad + soak.inputs.get("valid_unsealed_frames", 0))
    # Each topic's own: every fuzzed message on it refused (rejected.<topic>) by some
    # service that reads it, or ignored unread by the recorder (ignored.<topic>).
    for key, sent in soak.inputs.items():
        if key.startswith("topic."):
            name = key.removeprefix("topic.")
            counted = sum(c.get(f"rejected.{name}", 0) for c in health.values()) \
                + health["recorder"].get(f"ignored.{name}", 0)
            assert counted >= sent, f"fuzzed {name}: {sent} sent, {counted} counted"
    # The recorder's file holds every tick it took, and it missed few (see above).
    recorder = health["recorder"]
    missing = sum(v for n, v in recorder.items() if n.startswith("missing."))
    assert missing <= MAX_MISSING_SHARE * recorder["recorded.joint_state"], missing
    from handover.view import summarize
    from services.recorder.segments import read_index

    # A segment per handover, every one closed and indexed, a row per joint state in them.
    segments = read_index(cell.recording)
    # (the person may hand over once more while the cell stops)
    assert sum(s.outcome == "success" for s in segments) >= len(rows), segments
    assert all(s.outcome in ("success", "stopped") for s in segments), segments
    rrd_rows = sum(summarize(cell.recording / s.file).get(L.TORQUE_APPLIED, 0)
                   for s in segments)
    # (At normal priority, loaded, the loop ran 820 ticks a second here, not 1000.)
    assert rrd_rows >= recorder["recorded.joint_state"] > 0.5 * (t1 - t0) * 1000
    # Flat memory: no process grew by more than MEMORY_GROWTH_MB, the restarted ones
    # (at least one of each) over their own lives.
    for name, growth in report["memory_growth_mb"].items():
        bound = RECORDER_GROWTH_MB if name.startswith("recorder:") else MEMORY_GROWTH_MB
        assert growth is None or growth < bound, (name, growth)
    for service in ("bridge", "gripper"):
        checked = [g for n, g in report["memory_growth_mb"].items()
                   if n.startswith(f"{service}:") and g is not None]
        assert checked or SOAK_S < 300, f"no {service} process lived long enough to check"
