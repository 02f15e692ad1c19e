"""`handover pair --code CODE --bridge HOST:PORT`: pair a headset of our UDP protocol.

The bridge logs a one-time code while no headset is paired (or when started with
--pair). This runs the exchange with the bridge's headset port (shared/pairing.py) and
writes the key the headset then seals its frames with (`--key-out`, mode 600): give it
to the headset program (simbot: --headset-key FILE; your own app: read "key", hex). The
bridge keeps its side in its pairing store, so both survive restarts; pairing again
replaces the key.
"""

from __future__ import annotations

import argparse
import socket
import sys
import time
from pathlib import Path

from shared.pairing import (
    PAIR_ACCEPT_MAGIC,
    PairingError,
    PairRequest,
    normalise_code,
    save_client_key,
)

ATTEMPTS = 5
ANSWER_TIMEOUT_S = 1.0


def pair(bridge: tuple[str, int], code: str, name: str,
         timeout_s: float = ANSWER_TIMEOUT_S) -> bytes:
    """The key of a new pairing with the bridge at `bridge`; PairingError or OSError if
    it does not answer or its answer does not prove the code."""
    request = PairRequest(name, normalise_code(code))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(timeout_s)
        for _ in range(ATTEMPTS):  # UDP: the request or the answer may be lost
            sock.sendto(request.datagram, bridge)
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                try:
                    reply, _ = sock.recvfrom(4096)
                except TimeoutError:
                    break
                if reply[:4] == PAIR_ACCEPT_MAGIC:
                    return request.finish(reply)
    raise PairingError("no_code", f"no answer from the bridge at {bridge[0]}:{bridge[1]} "
                                  f"after {ATTEMPTS} tries: wrong address, the code is used "
                                  "or expired, or the code is wrong (the bridge logs why)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover pair", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--code", required=True, help="the code the bridge logged (K7QD-M2XP)")
    p.add_argument("--bridge", required=True, metavar="HOST:PORT",
                   help="the bridge's headset UDP port (its --udp)")
    p.add_argument("--name", default=socket.gethostname(),
                   help="this headset's name in the bridge's store (default: the host name)")
    p.add_argument("--key-out", required=True, metavar="FILE",
                   help="where the headset's key goes (mode 600)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    host, _, port = args.bridge.rpartition(":")
    try:
        key = pair((host or "127.0.0.1", int(port)), args.code, args.name)
    except ValueError as exc:  # PairingError too
        print(f"handover pair: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"handover pair: {args.bridge}: {exc}", file=sys.stderr)
        return 2
    save_client_key(Path(args.key_out), args.name, key)
    print(f"paired {args.name!r} with the bridge at {args.bridge}; key in {args.key_out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
