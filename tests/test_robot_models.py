"""The robot models by name: each model's URDF, frames and limits, checked against
independent sources (franky-sim's own FR3 files, the Panda's URDF)."""

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from services.simbot.core import SimRobot
from shared.kinematics import FrankaKinematics
from shared.params import SimbotParams
from shared.robot import FR3, PANDA, READY_Q, robot_model


@pytest.fixture(scope="module")
def franky_sim_assets() -> Path:
    """franky-sim's own FR3 files (only the tests that compare with them need it)."""
    return Path(pytest.importorskip("franky_sim").__file__).parent / "assets"


def _model(path: Path) -> pin.Model:
    return pin.buildModelFromUrdf(str(path))


def test_the_fr3_copy_has_franky_sims_kinematics_and_masses(franky_sim_assets):
    ours, theirs = _model(FR3.urdf_path()), _model(franky_sim_assets / "fr3.urdf")
    assert list(ours.names) == list(theirs.names)
    for a, b in zip(ours.jointPlacements, theirs.jointPlacements):
        assert np.allclose(a.homogeneous, b.homogeneous)
    for a, b in zip(ours.inertias, theirs.inertias):
        assert a.mass == pytest.approx(b.mass)
        assert np.allclose(a.inertia, b.inertia)
    ours_tcp = FrankaKinematics(FR3).tcp_pose(READY_Q)
    data = theirs.createData()
    q = np.zeros(theirs.nq)
    q[:7] = READY_Q
    pin.framesForwardKinematics(theirs, data, q)
    assert np.allclose(ours_tcp, data.oMf[theirs.getFrameId("fr3_hand_tcp")].homogeneous)


def test_the_fr3_limits_are_the_ones_franky_sim_simulates(franky_sim_assets):
    # franky-sim's MJCF (from mujoco_menagerie) carries the FR3's joint ranges and
    # actuator force ranges: an independent copy of the Franka documentation's figures.
    root = ET.parse(franky_sim_assets / "fr3.xml").getroot()
    joints = {j.get("name"): j for j in root.iter("joint") if j.get("name")}
    for i, name in enumerate(FR3.arm_joint_names):
        lo, hi = (float(v) for v in joints[name].get("range").split())
        assert (lo, hi) == (FR3.limits.q_min[i], FR3.limits.q_max[i]), name
        force = joints[name].get("actuatorfrcrange")
        if force:
            assert float(force.split()[1]) == FR3.limits.tau_max[i]


def test_the_models_differ_where_the_arms_differ():
    assert PANDA.limits.q_min[5] < 0 < FR3.limits.q_min[5]  # joint 6: FR3 from 0.54 rad
    assert FR3.limits.dq_max[4] > PANDA.limits.dq_max[4]  # faster wrist
    assert FR3.tcp_frame == "fr3_hand_tcp" and PANDA.tcp_frame == "panda_hand_tcp"
    with pytest.raises(ValueError, match="unknown robot model 'ur5'.*panda, fr3"):
        robot_model("ur5")


@pytest.mark.parametrize("name", ["panda", "fr3"])
def test_simbot_simulates_either_model_with_its_own_limits(name):
    robot = SimRobot(SimbotParams(robot=name))
    assert robot.robot.name == name
    assert np.allclose(robot.q, READY_Q) and robot.width == pytest.approx(0.08)
    # A start pose legal for the Panda but outside the FR3's joint 6 range.
    bad = READY_Q.copy()
    bad[5] = 0.1
    if name == "fr3":
        with pytest.raises(ValueError, match="joint 6"):
            robot.reset(bad, 0.08)
    else:
        robot.reset(bad, 0.08)


@pytest.mark.e2e
def test_a_controller_built_for_another_arm_sends_no_torque(tmp_path):
    """simbot simulates a Panda; a controller started with the FR3's limits hears the
    robot's RobotInfo, says so, and never answers: the arm stays on its brakes."""
    import threading
    import time

    from handover.procs import wait_until
    from shared import messages as m
    from tests.cell import cell

    events: list[m.Event] = []
    commands: list[m.TorqueCommand] = []
    lock = threading.Lock()

    def keep(kind, sink):
        def handler(sample):
            with lock:
                sink.append(kind.decode(sample.payload.to_bytes()))
        return handler

    def subscribe(session, topics):  # before the controller starts: it says this once
        return [session.declare_subscriber(topics.events("*"), keep(m.Event, events)),
                session.declare_subscriber(topics.torque_command,
                                           keep(m.TorqueCommand, commands))]

    with cell("realtime", tmp_path, controller_args=("--robot", "fr3"), subscribe=subscribe):
        assert wait_until(lambda: any(e.code == "robot_model_mismatch" for e in events),
                          15.0), [e.code for e in events]
        with lock:
            commands.clear()
        time.sleep(0.5)
        with lock:
            assert not commands, "a mismatched controller sent torques"
        mismatch = next(e for e in events if e.code == "robot_model_mismatch")
        assert "panda" in mismatch.detail and "--robot panda" in mismatch.detail
