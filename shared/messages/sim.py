"""Simulation only (simbot): its simulated headset's datagram count, where its simulated
person's hand truly is, and the verdict on a simulated handover."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from shared.messages.fields import POSE, STAMP, Count, Flag, Scalar, Text
from shared.messages.schema import Message


class HeadsetSent(Message):
    """Simulation only: simbot's simulated (or replayed) headset had sent `count` datagrams
    in all before the state stamped `stamp`. In lockstep the bridge takes in exactly those
    for that state: loopback UDP usually lands at once, but not always under load."""

    stamp: float
    count: int
    SCHEMA: ClassVar = {"stamp": STAMP, "count": Count()}


class PersonHand(Message):
    """Simulation only: where simbot's simulated person's palm is at `stamp` (the truth,
    not a headset's measurement: base frame, (px, py, pz, qx, qy, qz, qw)) and whether it
    still holds the object. simbot publishes it every tick while it follows another
    simulator's arm, so that that simulator moves its copy of the object with the hand."""

    stamp: float
    palm_pose: np.ndarray
    held: bool
    SCHEMA: ClassVar = {"stamp": STAMP, "palm_pose": POSE, "held": Flag()}


FAILURES = ("", "contact", "drop", "timeout", "reflex")


class HandoverOutcome(Message):
    """The verdict on a simulated handover (HandoverSim's rules), published once.

    failure: "" on success, else "contact", "drop", "timeout" or "reflex" (a Franka
    reflex stopped the arm; the event log has which). t_a (s): robot start to the fingers
    closing on the object (negative when they never did). t: when decided.
    """

    stamp: float
    object: str
    motion: str
    seed: int
    success: bool
    failure: str
    t_a: float
    released: bool
    SCHEMA: ClassVar = {
        "stamp": STAMP, "object": Text(64), "motion": Text(32), "seed": Count(),
        "success": Flag(), "failure": Text(16, FAILURES), "t_a": Scalar(), "released": Flag(),
    }
