"""A Zenoh client for the secure cell's tests, run as its own process.

It opens its session as every service does (shared.bus, with the Zenoh config it is
given), prints {"open": true} once the router let it in, then for --seconds publishes
the messages it is told to (tagged, so that the receiver can tell whose got through) and
counts the joint states it receives; it ends with {"joint_states": N}. A client the
router refuses waits inside Zenoh for ever: the test bounds that wait and kills it.

    python -m tests.secure_probe --zenoh-config FILE --prefix P --tag 7 \
        --publish hand_target torque_command --seconds 3
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from shared import messages as m
from shared.bus import load_bus_config, open_session

KINDS = ("hand_target", "torque_command", "gripper_command", "robot_request")
PROBE_TAGS = 900_000  # tags from here on: far above any service's own sequence numbers


def tagged(kind: str, tag: int) -> m.Message:
    """A valid message of `kind` that carries `tag` (and asks nothing of a robot: an
    untracked hand, zero torque, a gripper stop)."""
    now = time.time()
    if kind == "hand_target":
        return m.HandTarget(stamp=now, grasp_pose=np.array([0.5, 0, 0.4, 0, 0, 0, 1.0]),
                            twist=np.zeros(6), palm_pose=np.array([0.5, 0, 0.4, 0, 0, 0, 1.0]),
                            tracking=False, object=f"probe-{tag}")
    if kind == "torque_command":
        return m.TorqueCommand(stamp=now, seq=tag, tau=np.zeros(7))
    if kind == "gripper_command":
        return m.GripperCommand(stamp=now, seq=tag, action="stop", width=0.0, speed=0.0,
                                force=0.0)
    if kind == "robot_request":
        return m.RobotRequest(stamp=now, action="stop", requested_by=f"probe-{tag}")
    raise ValueError(kind)


def tag_of(kind: str, msg: m.Message) -> int | None:
    """The tag a probe put in a message, or None (a service's own message)."""
    text = {"hand_target": lambda: msg.object, "robot_request": lambda: msg.requested_by}
    if kind in text:
        value = text[kind]()
        return int(value[6:]) if value.startswith("probe-") else None
    return msg.seq if msg.seq >= PROBE_TAGS else None



def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--zenoh-config", required=True)
    p.add_argument("--prefix", required=True)
    p.add_argument("--tag", type=int, required=True)
    p.add_argument("--publish", nargs="*", default=[], choices=KINDS)
    p.add_argument("--seconds", type=float, default=3.0)
    args = p.parse_args(argv)
    bus = load_bus_config(None, zenoh_config=args.zenoh_config, prefix=args.prefix)
    topics = bus.topics
    with open_session(bus) as session:
        print(json.dumps({"open": True}), flush=True)
        states = []
        sub = session.declare_subscriber(topics.joint_state, lambda s: states.append(1))
        pubs = {kind: session.declare_publisher(getattr(topics, kind)) for kind in args.publish}
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            for kind, pub in pubs.items():
                pub.put(tagged(kind, args.tag).encode())
            time.sleep(0.05)
        sub.undeclare()
        print(json.dumps({"joint_states": len(states)}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
