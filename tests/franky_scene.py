"""A franky-sim server with a handover's object in it, held by the simulated person's hand:
`python -m tests.franky_scene --hostname 127.0.x.y --object cardboard_box [--connect
ENDPOINT --prefix PREFIX]`.

franky-sim simulates the FR3 and its hand behind the real robot's network protocol but has
no person and no object. For a handover against it, this server adds the catalog object
where simbot's simulated person holds it at the start (PALM_START), welded to a kinematic
(mocap) body that stands for the person's palm, so that franky-sim's fingers close on a
real body of the right shape and its hand reports the grasp; and it starts the arm at the
ready pose, as simbot does. simbot --follow runs the person, the headset and the judge
around franky-sim's arm and publishes where the palm truly is (PersonHand) every tick: with
--connect, each step of franky-sim first puts the palm there, so the object moves as the
person moves it, and lets go of the weld when the person lets go. Test fixture only: it
imports franky-sim, a development dependency.
"""

from __future__ import annotations

import argparse
import threading
import xml.etree.ElementTree as ET

import franky_sim
import mujoco
from franky_sim.mujoco_simulator import MujocoSimulator

from services.simbot.person import PALM_START
from shared import messages as m
from shared.bus import BusConfig, open_session
from shared.catalog import lookup
from shared.geometry import matrix_to_quat
from shared.robot import READY_Q

HAND_BODY, OBJECT_BODY, HOLD_WELD = "person_palm", "held_object", "person_hold"


def _wxyz(xyzw) -> str:
    x, y, z, w = xyzw
    return f"{w:.9f} {x:.9f} {y:.9f} {z:.9f}"


class HandoverScene(MujocoSimulator):
    """franky-sim's scene with the person's palm (a mocap body) holding the object (a free
    body, welded to the palm until the person lets go)."""

    def __init__(self, object_name: str) -> None:
        super().__init__()
        self.hand: m.PersonHand | None = None  # the newest, set by the subscriber
        self.bus: tuple = ()  # the session and subscriber that set it
        obj = lookup(object_name)
        pose = PALM_START @ obj.in_palm.matrix()
        ET.SubElement(self.worldbody, "body", name=HAND_BODY, mocap="true",
                      pos=" ".join(f"{v:.6f}" for v in PALM_START[:3, 3]),
                      quat=_wxyz(matrix_to_quat(PALM_START[:3, :3])))
        body = ET.SubElement(self.worldbody, "body", name=OBJECT_BODY,
                             pos=" ".join(f"{v:.6f}" for v in pose[:3, 3]),
                             quat=_wxyz(matrix_to_quat(pose[:3, :3])))
        ET.SubElement(body, "freejoint", name="held_object_joint")
        size = list(obj.size) + [0.0] * (3 - len(obj.size))
        ET.SubElement(body, "geom", name="object", type=obj.shape,
                      size=" ".join(f"{v:.6f}" for v in size), mass=f"{obj.mass:.4f}",
                      friction=f"{obj.friction} 0.005 0.0001", condim="4",
                      rgba="0.8 0.6 0.3 1")
        # Held as simbot's person holds it: a firm weld at the pose the scene starts in.
        ET.SubElement(self.scene.find("equality"), "weld", name=HOLD_WELD,
                      body1=OBJECT_BODY, body2=HAND_BODY, solref="0.005 1")

    def _start(self) -> None:
        super()._start()
        model = self.model
        self._mocap = int(model.body_mocapid[mujoco.mj_name2id(
            model, mujoco.mjtObj.mjOBJ_BODY, HAND_BODY)])
        self._weld = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, HOLD_WELD)

    def _step(self) -> None:
        hand = self.hand
        if hand is not None:
            data, pose = self.data, hand.palm_pose
            data.mocap_pos[self._mocap] = pose[:3]
            x, y, z, w = pose[3:]
            data.mocap_quat[self._mocap] = (w, x, y, z)
            data.eq_active[self._weld] = 1 if hand.held else 0
        super()._step()


def follow_the_hand(sim: HandoverScene, bus: BusConfig) -> None:
    """Subscribe to the person's hand (in a thread of its own: the cell's router, which the
    session waits for, starts only once franky-sim listens)."""
    session = open_session(bus)

    def on_hand(sample) -> None:
        sim.hand = m.PersonHand.decode(sample.payload.to_bytes())

    # Kept on the scene: a dropped subscriber is undeclared.
    sim.bus = (session, session.declare_subscriber(bus.topics.person_hand, on_hand))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--hostname", required=True)
    p.add_argument("--object", required=True)
    p.add_argument("--connect", help="the cell's Zenoh router, to follow the person's hand")
    p.add_argument("--prefix", default=BusConfig().prefix)
    args = p.parse_args()
    with HandoverScene(args.object) as sim:
        robot = sim.add_robot(initial_q=tuple(float(v) for v in READY_Q),
                              initial_hand_width=0.08)
        if args.connect:
            bus = BusConfig(mode="client", connect=(args.connect,), prefix=args.prefix)
            threading.Thread(target=follow_the_hand, args=(sim, bus), daemon=True).start()
        with franky_sim.SimulationServer(sim, hostname_candidates=[args.hostname]) as server:
            print(f"Connect to the server using '{robot.hostname}' as the robot IP address",
                  flush=True)
            try:
                server.run_forever()
            except KeyboardInterrupt:
                pass


if __name__ == "__main__":
    main()
