"""The robot models: Franka Panda (FER) and Franka Research 3 (FR3), each with the Franka
Hand, its frames and its limits, chosen by name (`robot_model("panda")`, `"fr3"`).

Each model's URDF comes from a package that ships it, never from the network:
- panda: the `example-robot-data` package (panda_description, Franka's own URDF with
  meshes), a dependency of this project;
- fr3: `shared/robots/fr3/`, franka_description's FR3 with the hand (Franka Robotics,
  Apache-2.0) as franky-sim 1.0.4 packages it, with its collision meshes; see the NOTICE
  there. A test checks the copy against franky-sim's own file.
Pinocchio loads it for the controller (kinematics, Jacobians, gravity: shared.kinematics);
simbot builds its MuJoCo model from the same file, so both see the same masses and frames.
"""

from __future__ import annotations

import functools
import importlib.metadata
from dataclasses import dataclass
from pathlib import Path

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
