"""The simulated human in MuJoCo: the hand carries the object until it lets go, and the
contacts the judge needs are told apart."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from handover.episode import run_episode
from services.simbot.model import ArmSim, build_spec
from services.simbot.scene import (
    DEFAULT_CONTACT_TIME_S,
    LIGHT_CONTACT_MASS_KG,
    OBJECT_BODY,
    HumanScene,
    add_human,
)
from shared.catalog import load_catalog
from shared.geometry import axis_angle_to_matrix, make_pose
from shared.kinematics import FrankaKinematics
from shared.params import SimbotParams
from shared.robot import PANDA


def scene(palm: np.ndarray, name: str = "cardboard_box"):
    obj = load_catalog()[name]
    spec = build_spec(SimbotParams())
    add_human(spec, obj, palm)
    model = spec.compile()
    data = mujoco.MjData(model)
    ids = ArmSim(model, PANDA)
    data.qpos[ids.arm_qpos] = SimbotParams().start_q
    data.qpos[ids.finger_qpos] = 0.04
    mujoco.mj_forward(model, data)
    return model, data, ids, HumanScene(model, data, ids.robot_bodies), obj


def step(model, data, ids, n=1):
    for _ in range(n):
        data.qfrc_applied[ids.arm_dof] = data.qfrc_bias[ids.arm_dof]  # hold the arm up
        mujoco.mj_step(model, data)


@pytest.mark.parametrize("name", ["cardboard_box", "banana", "spoon", "plastic_cup"])
def test_the_hand_carries_the_object_as_the_catalog_holds_it(name):
    palm = make_pose(np.array([0.6, 0.0, 0.3]), np.eye(3))
    model, data, ids, human, obj = scene(palm, name)
    for k in range(1000):  # 20 cm sideways and 17 degrees in 1 s
        moved = make_pose(palm[:3, 3] + [0, 0.2 * k / 1000, 0],
                          axis_angle_to_matrix([1, 0, 0], 0.3 * k / 1000))
        human.move_hand(moved)
        step(model, data, ids)
    step(model, data, ids, 200)
    expected = moved @ obj.in_palm.matrix()
    assert np.linalg.norm(human.object_pose()[:3, 3] - expected[:3, 3]) < 0.005


def test_a_released_object_falls():
    palm = make_pose(np.array([0.6, 0.0, 0.3]), np.eye(3))
    model, data, ids, human, _ = scene(palm)
    step(model, data, ids, 100)
    z0 = human.contacts().object_height
    human.release()
    step(model, data, ids, 300)
    assert human.contacts().object_height < z0 - 0.1 and not human.held


def test_the_robot_touching_the_hand_is_seen():
    tcp = FrankaKinematics().tcp_pose(np.array(SimbotParams().start_q))
    far = make_pose(np.array([0.6, 0.3, 0.3]), np.eye(3))
    model, data, ids, human, _ = scene(far)
    step(model, data, ids, 5)
    assert not human.contacts().robot_touches_hand
    # Put the palm right on the gripper's fingers.
    human.move_hand(make_pose(tcp[:3, 3] + [0.0, 0.0, 0.005], np.eye(3)))
    step(model, data, ids, 5)
    assert human.contacts().robot_touches_hand


def test_the_next_handover_starts_with_the_object_in_the_hand_and_the_arm_at_rest():
    from services.simbot.person import PALM_START, SimulatedPerson

    params = SimbotParams()
    person = SimulatedPerson.build(params, "banana", "translation", seed=4)
    held = np.linalg.inv(PALM_START) @ person.scene.object_pose()
    robot = person.robot
    for k in range(300):  # the hand lets go; the object falls away from it
        if k == 10:
            person.scene.release()
        person.before_step(robot.time)
        robot.step(None)  # the brakes hold the arm
    assert not person.scene.held
    moved = np.linalg.inv(PALM_START) @ person.scene.object_pose()
    assert np.linalg.norm(moved[:3, 3] - held[:3, 3]) > 0.01
    t0 = robot.time
    robot.return_to(np.array(params.start_q), params.start_width)
    person.restart(t0, seed=5)
    assert person.scene.held and person.t0 == t0 and person.seed == 5
    assert robot.time == t0  # the clock goes on (the headset's stamps stay monotonic)
    assert np.allclose(robot.q, params.start_q) and np.allclose(robot.dq, 0.0)
    for _ in range(100):
        person.before_step(robot.time)
        robot.step(None)
    # Held again where the hold was made: the weld starts satisfied, nothing jumps.
    again = np.linalg.inv(person.motion.palm(robot.time - t0)) @ person.scene.object_pose()
    assert np.linalg.norm(again[:3, 3] - held[:3, 3]) < 0.005
    assert not person.after_step(robot.time).done  # a new judge, counting from t0


def test_the_hand_the_robot_can_touch_is_the_hand_the_headset_reports():
    """Every digit joint the simulated headset sends lies on the bone of a collision
    digit (within 1 mm of its axis, one finger radius inside its surface), and a right
    hand's thumb is on the side the skeleton puts it: a skeleton that disagreed with the
    physics would put the finger repulsors beside the fingers they guard."""
    from services.simbot.headset import SimulatedHeadset
    from shared.hand_model import FINGER_RADIUS, open_hand_offsets

    palm = make_pose(np.array([0.6, 0.05, 0.3]), axis_angle_to_matrix(
        np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2]), 0.7))
    *_, human, _ = scene(palm)
    joints = SimulatedHeadset(np.eye(4)).skeleton(palm)[:, :3, 3]
    for j in range(2, 26):
        if j in (2, 6, 11, 16, 21):  # metacarpals: inside the palm
            continue
        inside = human.distance_to_hand(joints[j] + 0.9 * FINGER_RADIUS * palm[:3, 2])
        assert inside == 0.0, f"joint {j} is not inside a collision digit"
        above = joints[j] + (FINGER_RADIUS + 0.002) * palm[:3, 2]
        assert 0.001 < human.distance_to_hand(above) < 0.003, f"joint {j}"
    thumb_tip = open_hand_offsets()[5]
    assert thumb_tip[1] < -0.05  # a right hand: the thumb on the palm frame's -y
    assert human.distance_to_hand(palm[:3, 3] + palm[:3, :3] @ thumb_tip) == 0.0


def object_solref(name: str) -> np.ndarray:
    model = scene(make_pose(np.array([0.6, 0.0, 0.3]), np.eye(3)), name)[0]
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    return model.geom_solref[list(model.geom_bodyid).index(body)]


def test_a_light_object_is_as_stiff_to_squeeze_as_the_spoon():
    """MuJoCo sets a contact's stiffness per unit of mass (solref's time constant): the
    15 g pen's is shortened so that mass / tau^2, its stiffness in force, is that of an
    object of LIGHT_CONTACT_MASS_KG (the spoon's 40 g); the spoon and heavier objects
    keep MuJoCo's default."""
    pen = load_catalog()["pen"]
    tau, ratio = object_solref("pen")
    assert ratio == 1.0 and tau < DEFAULT_CONTACT_TIME_S
    assert pen.mass / tau ** 2 == pytest.approx(LIGHT_CONTACT_MASS_KG
                                                / DEFAULT_CONTACT_TIME_S ** 2)
    for name in ("spoon", "cardboard_box"):
        assert object_solref(name)[0] == pytest.approx(DEFAULT_CONTACT_TIME_S)


def test_a_pen_squeezed_by_the_fingers_is_held_and_handed_over():
    """The 15 g pen, held across the palm: with MuJoCo's mass-scaled contact the
    Franka Hand's 20 N sank the pads through it (the fingers closed to 0.4 cm on its
    1.2 cm) and it fell, in all 20 of the wide set's trials."""
    result = run_episode("pen", "rotation", 1)
    assert result.success, result.failure
