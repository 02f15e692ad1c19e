"""A franky-sim server with a handover's object in it: `python -m tests.franky_scene
--hostname 127.0.x.y --object cardboard_box`.

franky-sim simulates the FR3 and its hand behind the real robot's network protocol but has
no person and no object. For a handover against it, this server adds the catalog object,
fixed to the world where simbot's simulated person holds it at the start (PALM_START), so
that franky-sim's fingers close on a real body of the right shape and its hand reports
the grasp; and it starts the arm at the ready pose, as simbot does. simbot --follow runs
the person, the headset and the judge around franky-sim's arm. Test fixture only: it
imports franky-sim, a development dependency.
"""

from __future__ import annotations

import argparse
import xml.etree.ElementTree as ET

import franky_sim
from franky_sim.mujoco_simulator import MujocoSimulator

from services.simbot.person import PALM_START
from shared.catalog import lookup
from shared.geometry import matrix_to_quat
from shared.robot import READY_Q


def add_object(sim: MujocoSimulator, name: str) -> None:
    """The object as a static body: the hand holding it still is what the person does."""
    obj = lookup(name)
    pose = PALM_START @ obj.in_palm.matrix()
    x, y, z, w = matrix_to_quat(pose[:3, :3])
    body = ET.SubElement(sim.worldbody, "body", name="held_object",
                         pos=" ".join(f"{v:.6f}" for v in pose[:3, 3]),
                         quat=f"{w:.9f} {x:.9f} {y:.9f} {z:.9f}")
    size = list(obj.size) + [0.0] * (3 - len(obj.size))
    ET.SubElement(body, "geom", name="object", type=obj.shape,
                  size=" ".join(f"{v:.6f}" for v in size),
                  friction=f"{obj.friction} 0.005 0.0001", condim="4",
                  rgba="0.8 0.6 0.3 1")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--hostname", required=True)
    p.add_argument("--object", required=True)
    args = p.parse_args()
    with MujocoSimulator() as sim:
        robot = sim.add_robot(initial_q=tuple(float(v) for v in READY_Q),
                              initial_hand_width=0.08)
        add_object(sim, args.object)
        with franky_sim.SimulationServer(sim, hostname_candidates=[args.hostname]) as server:
            print(f"Connect to the server using '{robot.hostname}' as the robot IP address",
                  flush=True)
            try:
                server.run_forever()
            except KeyboardInterrupt:
                pass


if __name__ == "__main__":
    main()
