"""The simulated robot: Franka Hand speeds, brakes on hold, start-pose checks, watchdog."""

from __future__ import annotations

import numpy as np
import pytest

from services.simbot.core import SimRobot, Watchdog
from shared.params import SimbotParams
from shared.robot import FRANKA_HAND


@pytest.fixture
def robot() -> SimRobot:
    return SimRobot(SimbotParams())


def hold_gravity(robot: SimRobot) -> np.ndarray:
    import mujoco

    mujoco.mj_forward(robot.model, robot.data)
    return robot.data.qfrc_bias[robot.ids.arm_dof].copy()


def run(robot: SimRobot, seconds: float) -> list[float]:
    widths = []
    for _ in range(int(seconds * 1000)):
        robot.step(hold_gravity(robot))
        widths.append(robot.width)
    return widths


def test_gripper_moves_to_a_width_at_the_commanded_speed(robot):
    robot.gripper("move", 0.02, 0.05, 0.0, 0.0, 0.0, seq=1)
    widths = np.array(run(robot, 1.6))
    reached = np.flatnonzero(np.abs(widths - 0.02) < 0.001)
    assert reached.size, "the hand never reached 2 cm"
    assert reached[0] / 1000 == pytest.approx(0.06 / 0.05, abs=0.15)  # 6 cm at 5 cm/s
    speed = np.abs(np.diff(widths)) * 1000
    assert speed.max() <= 0.05 * 1.3
    assert widths[-1] == pytest.approx(0.02, abs=0.001)
    assert robot.hand.target.action == "idle"


def test_gripper_never_exceeds_the_franka_hand_speed(robot):
    robot.gripper("move", 0.0, 1.0, 0.0, 0.0, 0.0, seq=1)  # asks for 1 m/s
    widths = np.array(run(robot, 1.2))
    assert np.abs(np.diff(widths)).max() * 1000 <= FRANKA_HAND.max_speed * 1.3
    assert widths[-1] == pytest.approx(0.0, abs=0.001)


def test_grasp_on_nothing_closes_and_reports_no_grasp(robot):
    robot.gripper("grasp", 0.03, 0.1, 20.0, 0.005, 0.005, seq=2)
    run(robot, 1.5)
    assert robot.width < 0.002
    assert not robot.hand.grasped


def test_brakes_hold_the_arm_exactly_still_and_release(robot):
    q0 = robot.q
    for _ in range(50):
        robot.step(None)  # no torque at all: gravity would make it fall
    assert robot.holding
    assert np.array_equal(robot.q, q0)
    assert np.all(robot.dq == 0.0)
    for _ in range(50):
        robot.step(np.zeros(7))  # released with no gravity compensation: it sags
    assert not robot.holding
    assert np.abs(robot.q - q0).max() > 1e-3


def test_the_external_torque_is_what_presses_on_the_arm_and_nothing_while_it_moves_freely():
    """JointState.tau_ext: the gripper module tells a finger pressing on the object from
    the springs' own rest by it (GripperModuleParams.contact_torque)."""
    import mujoco

    from services.simbot.model import build_spec

    params = SimbotParams()
    free = SimRobot(params)
    tcp = free.data.site_xpos[free.tcp_site].copy()  # at the start pose, fingers down
    spec = build_spec(params)
    block = spec.worldbody.add_body(name="block", pos=[tcp[0], tcp[1], tcp[2] - 0.06])
    block.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 0.05, 0.01])
    robot = SimRobot(params, spec)
    arm = robot.ids.arm_dof
    jac = np.zeros((3, robot.model.nv))
    seen_free = []
    for _ in range(700):  # the TCP pushed down at 10 N (damped) onto the block below
        mujoco.mj_jacSite(robot.model, robot.data, jac, None, robot.tcp_site)
        j = jac[:, arm]
        robot.step(hold_gravity(robot) + j.T @ (np.array([0.0, 0.0, -10.0]) - 30.0 * (j @ robot.dq))
                   - robot.dq)
        seen_free.append(np.abs(robot.external).max())
    assert max(seen_free[:150]) < 1e-6  # on its way down nothing touches it
    # Resting on the block: the block holds up the 10 N push, J^T (0, 0, 10).
    assert np.allclose(robot.external, j.T @ np.array([0.0, 0.0, 10.0]), atol=0.5)
    assert np.abs(robot.external).max() > 2.0
    for _ in range(5):
        robot.step(None)  # the brakes hold it: no torque is external then
    assert np.array_equal(robot.external, np.zeros(7))


def test_torques_beyond_the_franka_limits_are_clipped(robot):
    assert robot.step(np.full(7, 500.0)) is True
    assert np.all(np.abs(robot.applied) <= np.array([87, 87, 87, 87, 12, 12, 12]) + 1e-9)


def test_start_pose_outside_the_joint_limits_is_refused(robot):
    bad = np.array(SimbotParams().start_q)
    bad[3] = 0.5  # joint 4 must stay in [-3.0718, -0.0698]
    with pytest.raises(ValueError, match="joint 4"):
        robot.reset(bad, 0.08)


def test_watchdog_arms_on_the_first_command_and_trips_after_the_timeout():
    dog = Watchdog(0.020)
    assert dog.stale(0.0) and not dog.tripped(0.0)  # waiting for a controller: no fault
    dog.feed(1.000)
    assert not dog.stale(1.019)
    assert dog.stale(1.021) and dog.tripped(1.021)
    dog.feed(1.030)
    assert not dog.tripped(1.031)


def test_a_grasp_whose_fingers_stop_closing_ends_even_while_they_are_pushed_about():
    """A finger on top of the object: the arm pushes it about, so the width never stays
    still, but it closes no further; the grasp ends within STUCK_TICKS as a real hand's
    does (here with the width inside the success band: reported held)."""
    from services.simbot.core import FrankaHandSim

    hand = FrankaHandSim(0.08)
    hand.command("grasp", 0.0425, 0.1, 20.0, 0.0375, 0.0375, 1, current=0.08)
    width, ticks = 0.08, 0
    while width > 0.065:  # closing freely at 0.1 m/s
        width -= 0.0001
        hand.force(width, -0.1, 0.001)
        ticks += 1
    assert hand.busy
    for k in range(FrankaHandSim.STUCK_TICKS + 5):
        wobble = 0.002 * np.sin(2 * np.pi * k / 50)  # +-2 mm at 25 cm/s peaks
        hand.force(0.066 + wobble, 0.25 * np.cos(2 * np.pi * k / 50), 0.001)
        if not hand.busy:
            break
    assert not hand.busy and hand.grasped
    assert FrankaHandSim.STUCK_TICKS - 60 <= k <= FrankaHandSim.STUCK_TICKS + 1


class _FakeSocket:
    """A socket whose bind(("", 0)) gets the next of `ports` (the kernel's choice)."""

    def __init__(self, ports: list[int], closed: list[int]) -> None:
        self.ports, self.closed, self.port = ports, closed, None

    def bind(self, address) -> None:
        assert address == ("", 0)
        self.port = self.ports.pop(0)

    def getsockname(self):
        return ("0.0.0.0", self.port)

    def close(self) -> None:
        self.closed.append(self.port)


def test_the_headset_sender_never_holds_the_bridges_port():
    from services.simbot.node import headset_sender

    ports, closed = [5005, 5005, 41234], []
    sock = headset_sender(("127.0.0.1", 5005), lambda: _FakeSocket(ports, closed))
    assert sock.getsockname()[1] == 41234 and closed == [5005, 5005]
    with pytest.raises(OSError, match="headset port 5005"):
        headset_sender(("127.0.0.1", 5005), lambda: _FakeSocket([5005] * 8, []))
    real = headset_sender(("127.0.0.1", 5005))  # a real socket: bound, on another port
    try:
        assert real.getsockname()[1] not in (0, 5005)
    finally:
        real.close()
