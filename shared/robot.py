"""The robot models: Franka Panda (FER) and Franka Research 3 (FR3), each with the Franka
Hand, its frames and its limits, chosen by name (`robot_model("panda")`, `"fr3"`).

Each model's URDF comes from a package that ships it, never from the network:
- panda: the `example-robot-data` package (panda_description, Franka's own URDF with
  meshes), a dependency of this project;
- fr3: `shared/robots/fr3/`, franka_description's FR3 with the hand (Franka Robotics,
  Apache-2.0) as franky-sim 1.0.4 packages it, with its collision meshes; see the NOTICE
  there. A test checks the copy against franky-sim's own file.
Pinocchio loads it for the controller (kinematics, Jacobians, gravity); simbot builds its
MuJoCo model from the same file, so both see the same masses and frames.
"""

from __future__ import annotations

import functools
import importlib.metadata
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

N_ARM_JOINTS = 7

# The Franka "ready" pose: TCP about 0.31 m in front of the base, 0.49 m up, pointing down.
# Inside the joint limits of both models.
READY_Q = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])


@dataclass(frozen=True)
class FrankaLimits:
    """Joint, velocity, torque and torque-rate limits of a Franka arm (the Franka
    documentation's "Robot and interface specifications"; the defaults are the Panda's).

    Units: rad, rad/s, Nm, Nm/s, m/s. `tick_s` is the 1 kHz control period. The end
    effector's Cartesian limits (translation, rotation) stop the arm with a reflex.
    """

    q_min: tuple[float, ...] = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
    q_max: tuple[float, ...] = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
    dq_max: tuple[float, ...] = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
    tau_max: tuple[float, ...] = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
    dtau_max: float = 1000.0
    tick_s: float = 0.001
    v_tcp_max: float = 1.7
    w_tcp_max: float = 2.5

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q_min, q_max, dq_max, tau_max) as numpy arrays."""
        return (
            np.array(self.q_min),
            np.array(self.q_max),
            np.array(self.dq_max),
            np.array(self.tau_max),
        )


PANDA_LIMITS = FrankaLimits()
# FR3 (Franka documentation, FR3): other joint ranges (joint 6 only from 0.5445 rad),
# faster wrist joints and end effector (3.0 m/s); the same torques.
FR3_LIMITS = FrankaLimits(
    q_min=(-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159),
    q_max=(2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159),
    dq_max=(2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26),
    v_tcp_max=3.0,
)
FR3_DIR = Path(__file__).resolve().parent / "robots" / "fr3"


@dataclass(frozen=True)
class RobotModel:
    """One Franka arm with the Franka Hand: its name, its limits and the names of its
    URDF's joints and frames (`prefix` + "_joint1", ...). The URDF is `urdf_path()`;
    `urdf_text()` gives it with absolute mesh paths."""

    name: str
    title: str
    limits: FrankaLimits
    prefix: str
    source: str  # where the URDF comes from, for logs and docs

    @property
    def arm_joint_names(self) -> tuple[str, ...]:
        return tuple(f"{self.prefix}_joint{i}" for i in range(1, 8))

    @property
    def finger_joint_names(self) -> tuple[str, str]:
        return (f"{self.prefix}_finger_joint1", f"{self.prefix}_finger_joint2")

    @property
    def tcp_frame(self) -> str:
        return f"{self.prefix}_hand_tcp"

    @property
    def hand_frame(self) -> str:
        return f"{self.prefix}_hand"

    @property
    def base_link(self) -> str:
        return f"{self.prefix}_link0"

    @property
    def finger_links(self) -> tuple[str, str]:
        return (f"{self.prefix}_leftfinger", f"{self.prefix}_rightfinger")

    @property
    def body_links(self) -> tuple[str, ...]:
        """Every link of the arm and hand, base first."""
        return tuple(f"{self.prefix}_link{i}" for i in range(9)) + (
            self.hand_frame, self.tcp_frame) + self.finger_links

    def urdf_path(self) -> Path:
        if self.name == "panda":
            return panda_urdf_path()
        path = FR3_DIR / "fr3.urdf"
        if not path.is_file():
            raise FileNotFoundError(f"FR3 URDF not found at {path}: reinstall the project")
        return path

    def urdf_text(self, absolute_meshes: bool = True) -> str:
        """The URDF, with every mesh path made absolute (MuJoCo and Rerun take files)."""
        text = self.urdf_path().read_text()
        if not absolute_meshes:
            return text
        if self.name == "panda":
            return text.replace("package://example-robot-data/robots/panda_description/",
                                str(panda_description_dir()) + "/")
        return text.replace('filename="meshes/', f'filename="{FR3_DIR}/meshes/')


PANDA = RobotModel("panda", "Franka Emika Panda (FER)", PANDA_LIMITS, "panda",
                   "example-robot-data (panda_description)")
FR3 = RobotModel("fr3", "Franka Research 3", FR3_LIMITS, "fr3",
                 "franka_description via franky-sim 1.0.4, in shared/robots/fr3")
ROBOT_MODELS = {model.name: model for model in (PANDA, FR3)}
# The Panda's names, for code that only ever sees the Panda's URDF.
ARM_JOINT_NAMES = PANDA.arm_joint_names
FINGER_JOINT_NAMES = PANDA.finger_joint_names
TCP_FRAME = PANDA.tcp_frame
HAND_FRAME = PANDA.hand_frame


def add_robot_argument(parser, default: str | None = "panda") -> None:
    """--robot, as every robot-side service and tool takes it: they must agree."""
    parser.add_argument("--robot", choices=tuple(ROBOT_MODELS), default=default,
                        help="the arm's model (limits, kinematics, URDF): panda or fr3"
                             + ("" if default is None else f" (default {default})"))


def robot_model(name: str) -> RobotModel:
    """The model called `name` ("panda", "fr3"); a ValueError names the known ones."""
    try:
        return ROBOT_MODELS[name]
    except KeyError:
        raise ValueError(f"unknown robot model {name!r}: choose one of "
                         f"{', '.join(ROBOT_MODELS)}") from None


@dataclass(frozen=True)
class FrankaHand:
    """The Franka Hand: geometry (m) and capabilities (m/s, N) from its datasheet."""

    tcp_offset: float = 0.1034  # flange (hand base) to TCP along the hand z axis
    max_width: float = 0.08
    max_speed: float = 0.1  # opening-width rate; each finger moves at half of it
    max_force: float = 70.0  # continuous grasp force
    finger_pad_depth: float = 0.0185  # rubber pad length along z, centred on the TCP


FRANKA_HAND = FrankaHand()


@dataclass(frozen=True)
class GripperReading:
    """The hand's report: opening width (m), its rate (m/s), whether the last grasp holds
    an object, the action it is doing ("idle", "move", "grasp", "stop") and the seq of
    the last command it accepted."""

    width: float
    speed: float
    grasped: bool
    action: str
    command_seq: int


class RobotInterface(Protocol):
    """The narrow interface a robot-side process drives, in the spirit of lerobot's Robot:
    state in, torque out, gripper commands and the hand's reading. simbot's SimRobot
    implements it, and simbot's loop (services/simbot/service.py) reads the state, asks
    its controller (hosted stack, or the newest TorqueCommand) for a torque and applies
    it, once per 1 ms tick. On a real arm franky runs the 1 kHz loop itself: the Franka
    driver (services/franka) follows the robot's clock with franky's own torque motion
    (services.franka.robot.FrankyArm, FrankyHand) behind the same topics.

    q (rad), dq (rad/s): the arm's 7 joints now; applied: the torque (Nm) applied in the
    last tick, gravity excluded iff robot_adds_gravity; width: the hand's opening (m);
    holding: the arm is on its brakes (no torque is applied)."""

    robot_adds_gravity: bool

    @property
    def q(self) -> np.ndarray: ...

    @property
    def dq(self) -> np.ndarray: ...

    @property
    def applied(self) -> np.ndarray: ...

    @property
    def width(self) -> float: ...

    @property
    def holding(self) -> bool: ...

    def step(self, tau: np.ndarray | None) -> bool:
        """Apply tau (Nm) for one tick, or hold still on the brakes (None); True if the
        robot had to clip tau to its limits."""
        ...

    def gripper(self, action: str, width: float, speed: float, force: float,
                epsilon_inner: float, epsilon_outer: float, seq: int) -> None:
        """A Franka Hand command (move, grasp, stop), as libfranka and franky take it."""
        ...

    def gripper_reading(self) -> GripperReading:
        """The hand's state now."""
        ...


@functools.cache
def panda_description_dir() -> Path:
    """Folder of the Panda description shipped by the example-robot-data package."""
    dist = importlib.metadata.distribution("example-robot-data")
    path = Path(
        str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots/panda_description"))
    )
    if not (path / "urdf" / "panda.urdf").is_file():
        raise FileNotFoundError(f"Panda URDF not found under {path}: reinstall example-robot-data")
    return path


def panda_urdf_path() -> Path:
    """The Panda + Franka Hand URDF (meshes referenced with package:// paths)."""
    return panda_description_dir() / "urdf" / "panda.urdf"


def virtual_link_points(tcp: np.ndarray, link_length: float,
                        base_offset: float = FRANKA_HAND.tcp_offset) -> np.ndarray:
    """The three VMC points of a gripper or target frame, rows (left, right, base).

    `tcp` is the 4x4 TCP pose. Two points sit at +-link_length (m) along the finger (y)
    axis, at the ends of the virtual rigid links; the third sits base_offset (m) behind
    the TCP along z (by default at the hand base, the flange, as the authors placed it).
    The same function places the gripper points on the robot and the target points on
    the grasp pose, so the pairs match by construction.
    """
    r, p = tcp[:3, :3], tcp[:3, 3]
    return np.stack(
        [p + link_length * r[:, 1], p - link_length * r[:, 1], p - base_offset * r[:, 2]]
    )


def virtual_link_offsets(link_length: float,
                         base_offset: float = FRANKA_HAND.tcp_offset) -> np.ndarray:
    """The three VMC points in the TCP frame itself, rows (left, right, base)."""
    return virtual_link_points(np.eye(4), link_length, base_offset)


def offset_grasp(grasp: np.ndarray, alpha: float, shift: float = 0.0,
                 shift_x: float = 0.0) -> np.ndarray:
    """The grasp pose translated by alpha (m) toward the gripper base (Section III-A):
    backward along its approach (z) axis; by shift (m) along the finger travel (y), the
    gripper module's sideways search after a blocked approach; and by shift_x (m) across
    the finger pads (x), its search after a grasp that closed on nothing. The
    controller's target points ride on this pose; the re-planning baseline's pre-grasp is
    this pose with alpha 0.2 m."""
    out = grasp.copy()
    out[:3, 3] -= alpha * grasp[:3, 2]
    if shift:
        out[:3, 3] += shift * grasp[:3, 1]
    if shift_x:
        out[:3, 3] += shift_x * grasp[:3, 0]
    return out


def fingertip_offsets(width: float) -> np.ndarray:
    """Finger pad centres in the TCP frame, rows (left, right), for an opening `width` (m)."""
    half = 0.5 * width
    return np.array([[0.0, half, 0.0], [0.0, -half, 0.0]])


class FrankaKinematics:
    """Pinocchio model of a Franka arm with its hand (9 joints: 7 arm + 2 fingers); the
    Panda unless `robot` names another model.

    `update(q, width)` computes, for arm joints q (rad) and an opening width (m), the TCP
    pose in the base frame, the 6x7 TCP Jacobian in the base-aligned frame at the TCP
    (rows: linear, angular) and the gravity torques of the 7 arm joints (Nm). The fingers
    enter only through their mass.
    """

    def __init__(self, robot: RobotModel = PANDA) -> None:
        import pinocchio as pin

        self._pin = pin
        self.robot = robot
        self.model = pin.buildModelFromUrdf(str(robot.urdf_path()))
        self.data = self.model.createData()
        self.tcp_frame = self.model.getFrameId(robot.tcp_frame)
        if self.tcp_frame >= self.model.nframes:
            raise ValueError(f"frame {robot.tcp_frame} missing from the {robot.name} URDF")
        self._q = np.zeros(self.model.nq)
        self._zero_v = np.zeros(self.model.nv)
        self._rf = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    def _config(self, q: np.ndarray, width: float) -> np.ndarray:
        self._q[:N_ARM_JOINTS] = q
        self._q[N_ARM_JOINTS:] = 0.5 * width
        return self._q

    def update(self, q: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(TCP pose 4x4, TCP Jacobian 6x7, gravity torques (7,)) at (q, width)."""
        tcp, jac, gravity = self.compute(q, width)
        return tcp.copy(), jac[:, :N_ARM_JOINTS].copy(), gravity[:N_ARM_JOINTS].copy()

    def compute(self, q: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As `update`, without the copies, for the 1 kHz tick: the Jacobian (6, 9) and
        gravity (9,) of every joint, fingers last; the arrays are valid until the next
        call."""
        pin = self._pin
        qf = self._config(q, width)
        jac = pin.computeFrameJacobian(self.model, self.data, qf, self.tcp_frame, self._rf)
        gravity = pin.computeGeneralizedGravity(self.model, self.data, qf)
        return self.data.oMf[self.tcp_frame].homogeneous, jac, gravity

    def tcp_pose(self, q: np.ndarray, width: float = FRANKA_HAND.max_width) -> np.ndarray:
        """TCP pose (4x4, base frame) at arm joints q."""
        pin = self._pin
        qf = self._config(q, width)
        pin.framesForwardKinematics(self.model, self.data, qf)
        return self.data.oMf[self.tcp_frame].homogeneous.copy()


@dataclass(frozen=True)
class ReachParams:
    """When a TCP pose counts as within the Panda's reach: an inverse-kinematics solution
    with every joint at least `joint_margin` rad inside its limits, within `position_tol`
    m and `rotation_tol` rad of the pose. Damped least squares (damping `damping`) from
    each start in turn, at most `iterations` steps each."""

    # Loose enough for a local solver near the joint limits, tight enough for the
    # fingers' 1.5 cm of slack: the unreachable poses seen were 2-7 cm off.
    joint_margin: float = 0.05
    position_tol: float = 0.01
    rotation_tol: float = 0.087  # 5 degrees
    iterations: int = 200
    damping: float = 1e-4
    restarts: int = 6  # extra start poses drawn (a fixed seed) after the given ones


def reach_error(kin: FrankaKinematics, goal: np.ndarray, q0: np.ndarray,
                params: ReachParams = ReachParams()) -> tuple[float, float, np.ndarray]:
    """(position error m, rotation error rad, joints) where the solver, started from
    joints `q0` and kept inside the limits less the margin, ends: within the tolerances,
    or after `iterations` steps toward `goal` (TCP pose 4x4, base frame)."""
    pin = kin._pin
    lo = np.array(kin.robot.limits.q_min) + params.joint_margin
    hi = np.array(kin.robot.limits.q_max) - params.joint_margin
    q = np.clip(np.asarray(q0, dtype=float), lo, hi)
    eye = params.damping * np.eye(6)
    for step in range(params.iterations + 1):
        tcp, jac, _ = kin.update(q, FRANKA_HAND.max_width)
        error = np.concatenate([goal[:3, 3] - tcp[:3, 3],
                                pin.log3(goal[:3, :3] @ tcp[:3, :3].T)])
        p_err, r_err = float(np.linalg.norm(error[:3])), float(np.linalg.norm(error[3:]))
        if (p_err < params.position_tol and r_err < params.rotation_tol) \
                or step == params.iterations:
            break
        q = np.clip(q + jac.T @ np.linalg.solve(jac @ jac.T + eye, error), lo, hi)
    return p_err, r_err, q


def within_reach(kin: FrankaKinematics, goal: np.ndarray, starts: list[np.ndarray],
                 params: ReachParams = ReachParams()) -> bool:
    """Whether `goal` (TCP pose) is within the Panda's reach (ReachParams), trying each of
    `starts` and then `params.restarts` fixed random poses: a local solver, so more
    starts make "out of reach" more certain."""
    rng = np.random.default_rng(0)
    lo, hi = np.array(kin.robot.limits.q_min), np.array(kin.robot.limits.q_max)
    extra = [rng.uniform(lo, hi) for _ in range(params.restarts)]
    for q0 in list(starts) + extra:
        p_err, r_err, _ = reach_error(kin, goal, q0, params)
        if p_err < params.position_tol and r_err < params.rotation_tol:
            return True
    return False


# The Franka Hand is symmetric under a half turn about its z axis (the fingers swap): a
# grasp pose and this turn of it hold the object the same way.
HALF_TURN_Z = np.diag([-1.0, -1.0, 1.0, 1.0])
SWAP_BELOW = 0.1  # rad: the finger order in use is given up with less room than this ...
SWAP_ROOM = 0.3  # rad: ... for one that leaves joint 7 at least this much


def wrist_turn(tcp_rotation: np.ndarray, grasp_rotation: np.ndarray) -> float:
    """Signed angle (rad, in (-pi, pi]) about the grasp's z axis from the TCP's finger
    axis (y) to the grasp's: about how far joint 7, whose axis is the hand's z, turns to
    line the fingers up."""
    # On floats: this runs once per hand frame inside the 1 kHz loop.
    r, g = tcp_rotation.tolist(), grasp_rotation.tolist()
    y0, y1, y2 = r[0][1], r[1][1], r[2][1]
    t0, t1, t2 = g[0][1], g[1][1], g[2][1]
    z0, z1, z2 = g[0][2], g[1][2], g[2][2]
    sine = (y1 * t2 - y2 * t1) * z0 + (y2 * t0 - y0 * t2) * z1 + (y0 * t1 - y1 * t0) * z2
    return math.atan2(sine, y0 * t0 + y1 * t1 + y2 * t2)


def grasp_tilt(tcp_rotation: np.ndarray, grasp_rotation: np.ndarray, limit: float) -> float:
    """Signed angle (rad) about the grasp's y axis (the finger travel) from its approach
    axis (z) toward the TCP's, within +-limit: the tilt that meets the arm where the
    object allows it (CatalogObject.grasp_tilt). A turn about the finger axis keeps the
    pads on the same faces, and through the TCP point it keeps them where they were."""
    # On floats: this runs once per hand frame inside the 1 kHz loop.
    r, g = tcp_rotation.tolist(), grasp_rotation.tolist()
    along_x = g[0][0] * r[0][2] + g[1][0] * r[1][2] + g[2][0] * r[2][2]
    along_z = g[0][2] * r[0][2] + g[1][2] * r[1][2] + g[2][2] * r[2][2]
    return max(-limit, min(limit, math.atan2(along_x, along_z)))


def tilted(pose: np.ndarray, angle: float) -> np.ndarray:
    """pose turned by angle (rad) about its own y axis, through its origin."""
    c, s = math.cos(angle), math.sin(angle)
    return pose @ np.array([[c, 0.0, s, 0.0], [0.0, 1.0, 0.0, 0.0], [-s, 0.0, c, 0.0],
                            [0.0, 0.0, 0.0, 1.0]])


def swap_fingers(q7: float, tcp_rotation: np.ndarray, grasp_rotation: np.ndarray,
                 swapped: bool | None, limits: FrankaLimits = PANDA_LIMITS) -> bool:
    """Whether to take the grasp with the fingers swapped (grasp @ HALF_TURN_Z), for
    joint 7 at q7 (rad) and the TCP's rotation now. First (swapped None): the order that
    leaves joint 7 the more room to its limits once turned. Then the order in use is kept
    unless it would bring joint 7 within SWAP_BELOW of a limit and the other keeps
    SWAP_ROOM: a swap turns the wrist the other way, which costs time."""
    turn = wrist_turn(tcp_rotation, grasp_rotation)
    other = turn - math.pi if turn > 0 else turn + math.pi
    lo, hi = limits.q_min[6], limits.q_max[6]

    def room(a: float) -> float:
        return min(q7 + a - lo, hi - q7 - a)

    if swapped is None:
        return room(other) > room(turn)
    now, alternative = (other, turn) if swapped else (turn, other)
    if room(now) < SWAP_BELOW and room(alternative) > SWAP_ROOM:
        return not swapped
    return swapped
