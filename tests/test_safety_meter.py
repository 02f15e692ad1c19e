"""The safety meter's figures (services.simbot.safety) from known motions of the real
MuJoCo scene: the hand moved and turned by its mocap body, the TCP's velocity set."""

import math

import mujoco
import numpy as np
import pytest

from services.simbot.person import SimulatedPerson
from services.simbot.safety import CLEARANCE_EVERY, FAR_M, SafetyMeter
from shared.geometry import axis_angle_to_matrix
from shared.params import SimbotParams

DT = 0.001


@pytest.fixture()
def scene():
    person = SimulatedPerson.build(SimbotParams(), "cardboard_box", "still", 0)
    person.scene.release()  # the hand moves alone: no object dragged through the arm
    return person.robot, person.scene


def _tcp(sim) -> np.ndarray:
    return sim.data.site_xpos[sim.tcp_site].copy()


def _place_hand(sim, scene, palm: np.ndarray) -> None:
    scene.move_hand(palm)
    mujoco.mj_forward(sim.model, sim.data)


def _palm_at(position: np.ndarray, rotation: np.ndarray | None = None) -> np.ndarray:
    palm = np.eye(4)
    palm[:3, 3] = position
    if rotation is not None:
        palm[:3, :3] = rotation
    return palm


def _run(meter, sim, scene, palms, tcp_velocity=(0.0, 0.0, 0.0)) -> None:
    """One meter tick per palm pose, the TCP still where the arm stands but reported
    moving at `tcp_velocity` (m/s)."""
    for k, palm in enumerate(palms, start=1):
        _place_hand(sim, scene, palm)
        sim.tcp_twist[3:] = tcp_velocity
        meter.update(k * DT)


def test_a_hand_swung_past_a_still_gripper_counts_its_own_speed_not_the_robots(scene):
    sim, scene = scene
    meter = SafetyMeter(sim, scene)
    near = _tcp(sim) + np.array([0.0, 0.0, -0.12])  # 12 cm below the TCP
    palms = [_palm_at(near + np.array([0.0, 0.001 * k, 0.0])) for k in range(30)]  # 1 m/s
    _run(meter, sim, scene, palms)
    f = meter.figures()
    assert f["peak_rel_speed_near_hand"] == pytest.approx(1.0, abs=1e-3)
    assert f["peak_rel_speed_near_still_hand"] == 0.0  # the hand never held still
    assert f["peak_tcp_speed"] == 0.0 and f["peak_tcp_speed_near_hand"] == 0.0
    assert 0.0 < f["min_hand_clearance"] < 0.12


def test_a_gripper_moving_at_a_still_hand_counts_as_the_robots_speed(scene):
    sim, scene = scene
    meter = SafetyMeter(sim, scene)
    palms = [_palm_at(_tcp(sim) + np.array([0.0, 0.0, -0.12]))] * 30
    _run(meter, sim, scene, palms, tcp_velocity=(0.3, 0.0, 0.4))
    f = meter.figures()
    assert f["peak_rel_speed_near_still_hand"] == pytest.approx(0.5, abs=1e-4)
    assert f["peak_rel_speed_near_hand"] == pytest.approx(0.5, abs=1e-4)
    assert f["peak_tcp_speed_near_hand"] == pytest.approx(0.5, abs=1e-4)
    assert f["peak_kinetic_energy_near_hand"] == 0.0  # the joints themselves are still


def test_a_turning_hand_moves_the_point_where_the_tcp_is(scene):
    """The hand turns about its palm's z axis at 2 rad/s with the TCP 10 cm off that axis:
    the hand's point at the TCP moves at 0.2 m/s."""
    sim, scene = scene
    meter = SafetyMeter(sim, scene)
    centre = _tcp(sim) + np.array([0.10, 0.0, 0.0])
    palms = [_palm_at(centre, axis_angle_to_matrix(np.array([0.0, 0.0, 1.0]), 2.0 * DT * k))
             for k in range(30)]
    _run(meter, sim, scene, palms)
    assert meter.figures()["peak_rel_speed_near_hand"] == pytest.approx(0.2, rel=1e-3)


def test_a_hand_far_from_the_tcp_counts_nothing_near_it(scene):
    sim, scene = scene
    meter = SafetyMeter(sim, scene)
    far = _tcp(sim) + np.array([0.0, 0.5, 0.3])
    palms = [_palm_at(far + np.array([0.001 * k, 0.0, 0.0])) for k in range(3 * CLEARANCE_EVERY)]
    _run(meter, sim, scene, palms, tcp_velocity=(0.2, 0.0, 0.0))
    f = meter.figures()
    assert f["peak_tcp_speed"] == pytest.approx(0.2)
    assert f["peak_rel_speed_near_hand"] == 0.0 and f["peak_tcp_speed_near_hand"] == 0.0
    assert 0.25 < f["min_hand_clearance"] <= FAR_M


def test_the_fastest_joint_is_taken_against_its_own_limit(scene):
    sim, scene = scene
    meter = SafetyMeter(sim, scene)
    limits = np.array(sim.robot.limits.dq_max)
    dof = np.asarray(sim.ids.arm_dof)
    for k, joint in enumerate((6, 4, 0)):  # the fastest on a slower-limited joint
        sim.data.qvel[dof] = 0.0
        sim.data.qvel[dof[joint]] = -(0.2 + 0.1 * k) * limits[joint]
        meter.update((k + 1) * DT)
    assert meter.figures()["peak_dq_ratio"] == pytest.approx(0.4)


def test_the_arm_s_kinetic_energy_near_the_hand_is_half_dq_m_dq(scene):
    sim, scene = scene
    _place_hand(sim, scene, _palm_at(_tcp(sim) + np.array([0.0, 0.0, -0.12])))
    meter = SafetyMeter(sim, scene)
    dof = np.asarray(sim.ids.arm_dof)
    sim.data.qvel[dof] = 0.0
    sim.data.qvel[dof[1]] = 0.5
    meter.update(DT)
    meter.update(2 * DT)
    full = np.zeros((sim.model.nv, sim.model.nv))
    mujoco.mj_fullM(sim.model, sim.data, full)
    expected = 0.5 * 0.25 * full[dof[1], dof[1]]
    assert meter.figures()["peak_kinetic_energy_near_hand"] == pytest.approx(expected, abs=1e-4)
    assert not math.isclose(expected, 0.0)


def test_the_clearance_is_the_nearest_pair_measured_one_by_one(scene):
    # The pairs it leaves unmeasured (by their bounds) never hold the nearest distance:
    # against every robot-hand pair measured by MuJoCo, at hand poses around the gripper.
    sim, scene = scene
    m, d = sim.model, sim.data
    tcp = _tcp(sim)
    rng = np.random.default_rng(7)
    fromto = np.zeros(6)
    for _ in range(40):
        turn = axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0, math.pi))
        _place_hand(sim, scene, _palm_at(tcp + rng.normal(0.0, 0.08, 3), turn))
        every_pair = min(mujoco.mj_geomDistance(m, d, r, h, FAR_M, fromto)
                         for r in scene.robot_geoms for h in scene.hand_geoms)
        assert scene.clearance(FAR_M) == pytest.approx(max(min(every_pair, FAR_M), 0.0),
                                                       abs=1e-9)
