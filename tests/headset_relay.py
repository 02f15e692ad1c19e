"""A process for the fault tests: the headset's Wi-Fi between the simulated headset and
the bridge. It forwards every datagram from LISTEN_PORT to the bridge's BRIDGE_PORT (and
the bridge's previews back to the headset),
except while told to lose them: a datagram "lose SECONDS" on CONTROL_PORT drops the
stream for that long (a hand out of view, a network gap). Its own process, so that the
test's work never delays the stream."""

from __future__ import annotations

import select
import signal
import socket
import sys
import time


def main() -> None:
    listen, bridge, control = (int(a) for a in sys.argv[1:4])
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    inbound = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    inbound.bind(("127.0.0.1", listen))
    commands = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    commands.bind(("127.0.0.1", control))
    drop_until = 0.0
    headset = None
    print("relay ready", flush=True)
    while True:
        ready, _, _ = select.select([inbound, commands], [], [], 1.0)
        if commands in ready:
            text = commands.recv(64).decode(errors="replace").split()
            if len(text) == 2 and text[0] == "lose":
                drop_until = time.monotonic() + float(text[1])
                print(f"losing the stream for {text[1]} s", flush=True)
        if inbound in ready:
            data, source = inbound.recvfrom(65536)
            if time.monotonic() < drop_until:
                continue
            if source == ("127.0.0.1", bridge):  # a preview: back to the headset
                if headset is not None:
                    inbound.sendto(data, headset)
            else:
                headset = source
                inbound.sendto(data, ("127.0.0.1", bridge))


if __name__ == "__main__":
    main()
