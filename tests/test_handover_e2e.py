"""Complete handovers end to end over Zenoh, in lockstep: simbot with the simulated person
and headset, the headset bridge, the controller and the gripper module, each its own
process. Each of the paper's four objects, after a translation and after a rotation, is
handed over with no contact with the hand, the fingers closing where the catalog says to
grasp it (box translation, spoon translation and cup rotation run in
tests/test_episode_matches_services.py, which also checks them against the episode); a
pull-away as the fingers close (Experiment II style) still ends in success."""

from __future__ import annotations

import math

import numpy as np
import pytest

from handover.demo import run_handover
from services.simbot.person import SimulatedPerson
from shared.catalog import lookup
from shared.geometry import rotation_angle
from shared.grasp import HALF_TURN_Z, grasp_tilt, tilted
from shared.kinematics import FrankaKinematics
from shared.params import SimbotParams

pytestmark = pytest.mark.e2e

# The simulated headset sees the hand with a per-session offset, 6 mm per axis
# (HeadsetModel.offset_std; "about 1 cm", docs/benchmark.md), that the person does not
# correct: the robot grasps where the headset put the object, within about that of the
# catalog's grasp (seed 1, whose offset is 5.7 mm: 5-7 mm, under 1.1 degrees). 2 cm is
# over three standard deviations per axis (an offset that long in about 1 % of seeds).
GRASP_WITHIN_M = 0.02
GRASP_WITHIN_DEG = 5.0


def grasp_error(obj: str, motion: str, seed: int, t_a: float,
                q: list[float]) -> tuple[float, float]:
    """(m, degrees) from the catalog's grasp of the object to the TCP when the fingers
    closed on it, from the simulator's own state: the arm's joints simbot published at
    t_a, and the palm where the simulated person (the same seed, the same script) held
    the object then. Either finger order is the catalog's grasp (symmetric_grasp), and so
    is any tilt about its finger axis within the object's grasp_tilt (the controller's
    grasp_tilt): the angle is what is left beyond them."""
    # The person rebuilt here never sees the gripper, so moves it triggers (after
    # activation, a pull-away) never start: only a motion scripted in time is replayed.
    assert motion in ("translation", "rotation"), motion
    person = SimulatedPerson.build(SimbotParams(), obj, motion, seed)
    entry = lookup(obj)
    grasp = person.motion.palm(t_a) @ entry.grasp_in_palm()
    tcp = FrankaKinematics().tcp_pose(np.array(q))
    limit = math.radians(entry.grasp_tilt)

    def beyond_tilt(ordered: np.ndarray) -> float:
        met = tilted(ordered, grasp_tilt(tcp[:3, :3], ordered[:3, :3], limit))
        return rotation_angle(tcp[:3, :3].T @ met[:3, :3])

    turn = min(beyond_tilt(grasp @ flip) for flip in (np.eye(4), HALF_TURN_Z))
    return float(np.linalg.norm(tcp[:3, 3] - grasp[:3, 3])), math.degrees(turn)


@pytest.mark.parametrize("obj, motion", [
    ("cardboard_box", "rotation"), ("banana", "translation"), ("banana", "rotation"),
    ("spoon", "rotation"), ("plastic_cup", "translation")])
def test_every_object_is_handed_over_after_a_move(obj, motion, tmp_path):
    r = run_handover(obj, motion, seed=1, profile="authoritative", out=tmp_path,
                     timeout_s=180.0, record=False,  # recording: tests/test_recording_e2e.py
                     joints=True)
    assert r["success"], r
    assert r["failure"] is None and r["t_a_s"] is not None and r["t_a_s"] < 13.0
    distance, angle = grasp_error(obj, motion, 1, r["t_a_s"], r["q_at_t_a"])
    assert distance < GRASP_WITHIN_M and angle < GRASP_WITHIN_DEG, (distance, angle)


def test_a_pull_away_while_the_fingers_close_still_ends_in_success(tmp_path):
    r = run_handover("cardboard_box", "pull_away", seed=2, profile="authoritative",
                     out=tmp_path, timeout_s=180.0, record=False)
    assert r["success"], r
    log = next(tmp_path.glob("*/gripper.log")).read_text()
    assert "hand moved while closing" in log  # the module reset, and tried again
    assert log.count("-> closing") >= 2


def test_a_mesh_object_is_handed_over_at_its_generated_grasp(tmp_path):
    """The mug: a mesh (configs/meshes/mug.stl) whose grasp nobody wrote, simulated as its
    convex parts, grasped where the generator chose (its rim wall, 4.5 mm)."""
    mug = lookup("mug")
    assert mug.shape == "mesh" and mug.grasp_source == "generated"
    r = run_handover("mug", "rotation", seed=1, profile="authoritative", out=tmp_path,
                     timeout_s=180.0, record=False, joints=True)
    assert r["success"], r
    distance, angle = grasp_error("mug", "rotation", 1, r["t_a_s"], r["q_at_t_a"])
    assert distance < GRASP_WITHIN_M and angle < GRASP_WITHIN_DEG, (distance, angle)
