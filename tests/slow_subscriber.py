"""A process for the soak test: a subscriber to every key of a cell that takes 20 ms
over each message (a viewer on a slow laptop, a logger on a full disk). Zenoh must drop
for it rather than let it hold the 1 kHz loop back. Argument: the cell's prefix."""

from __future__ import annotations

import os
import sys
import threading
import time

from shared.bus import BusConfig, open_session, stop_on_signals

SECONDS_PER_MESSAGE = 0.02


def main() -> None:
    prefix, endpoint = sys.argv[1], sys.argv[2]
    bus = BusConfig(mode="client", connect=(endpoint,), prefix=prefix)
    seconds = float(os.environ.get("SLOW_S", SECONDS_PER_MESSAGE))
    stop: threading.Event = stop_on_signals()
    with open_session(bus) as session:
        sub = session.declare_subscriber(f"{prefix}/**",
                                         lambda _sample: time.sleep(seconds))
        print("slow subscriber ready", flush=True)
        stop.wait()
        sub.undeclare()


if __name__ == "__main__":
    main()
