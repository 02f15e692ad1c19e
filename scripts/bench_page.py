"""The headset page's frame time in the emulator with its XR panel hidden and shown.

The bridge alone (configs/cells/bench-headset.toml, calibrated), the page in headless
Chromium with Meta's WebXR emulator as a Quest 3, the right hand tracked and streamed.
Rounds alternate: the panel hidden, then called by a long pinch of the free (left) hand
and left shown, then hidden with its Hide button, and so on; each round counts the XR
frames the page draws over --seconds on the page's own clock. Prints the mean frame time
per round and the median shown round's against the median hidden one's (the emulator
paces frames at the Quest 3's 120 Hz: 8.3 ms is as fast as it draws).

Usage: .venv/bin/python -m scripts.bench_page [--rounds N] [--seconds S] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

from handover.procs import ServiceGroup, free_port, free_udp_port, machine
from scripts.bench_headset import bridge_plan, store
from shared.bus import BusConfig, open_session
from shared.pairing import PairingStore

PANEL_AT = np.array([-0.2, 1.4, -0.45])  # WebXR: ahead, left, chest high
REST = (-0.3, 1.0, -0.2)  # where the free hand waits while a round is timed


def frame_time_ms(quest, seconds: float) -> float:
    """The mean time (ms) between the page's XR frames over `seconds`."""
    read = "[window.handoverPage.view.drawnFrames, performance.now()]"
    f0, t0 = quest.page.evaluate(read)
    quest.settle(seconds)
    f1, t1 = quest.page.evaluate(read)
    return (t1 - t0) / max(f1 - f0, 1)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=3, help="rounds of each (default 3)")
    p.add_argument("--seconds", type=float, default=5.0, help="per round (default 5)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    from playwright.sync_api import sync_playwright

    from tests.headset_page import (
        CHROMIUM_FLAGS,
        EmulatedQuest,
        HandPlacer,
        chromium,
        press,
        summon,
    )

    tmp = Path(tempfile.mkdtemp(prefix="bench-page-"))
    store(tmp / "calibration.json")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="router", listen=(endpoint,),
                    prefix=f"handover/bench/{uuid.uuid4().hex[:10]}")
    rounds: dict[str, list[float]] = {"hidden": [], "shown": []}
    with sync_playwright() as pw, open_session(bus), ServiceGroup() as group:
        group.start_all(bridge_plan(endpoint, bus.prefix, free_udp_port(), web := free_port(),
                                    free_udp_port(), free_port(), tmp), tmp)
        time.sleep(3.0)
        browser = pw.chromium.launch(executable_path=chromium(), args=CHROMIUM_FLAGS)
        quest = EmulatedQuest(browser, f"http://127.0.0.1:{web}/",
                              PairingStore(tmp / "pairing.json").page_token)
        quest.start()
        HandPlacer(quest, pinch=0.0)  # the holding hand, streamed
        free = HandPlacer(quest, pinch=1.0, hand="left", origin=(-0.3, 1.2, -0.4))
        quest.set_pinch(0.0, "left")
        for _ in range(args.rounds):
            quest.set_hand(REST, hand="left")  # the free hand aside, tracked, in both
            quest.settle(1.0)
            rounds["hidden"].append(frame_time_ms(quest, args.seconds))
            summon(quest, free, PANEL_AT)
            quest.set_hand(REST, hand="left")
            quest.settle(1.0)
            rounds["shown"].append(frame_time_ms(quest, args.seconds))
            press(quest, free, "hide")
        quest.end()
        browser.close()
    # The median round: a round the VM stalled in says little of the page.
    hidden, shown = (float(np.median(rounds[k])) for k in ("hidden", "shown"))
    results = {"rounds": {k: [round(v, 2) for v in r] for k, r in rounds.items()},
               "hidden_ms": round(hidden, 2), "shown_ms": round(shown, 2),
               "shown_vs_hidden": round(shown / hidden, 3), "machine": machine()}
    print(json.dumps(results) if args.json
          else "\n".join(f"{k:16s} {v}" for k, v in results.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
