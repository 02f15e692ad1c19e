"""The MuJoCo robot's parameters (services.simbot), from a TOML file's [simbot] table."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from shared.params.loader import _require, build, read_toml


@dataclass(frozen=True)
class SimbotParams:
    """MuJoCo robot: physics and actuator realism, watchdog.

    armature (kg m^2) and damping (Nm s/rad) per arm joint; timestep (s) of the physics,
    one control tick per step; watchdog_s: no fresh command for this long of the
    robot's own clock (its ticks, not the host's wall time) holds the arm;
    reflexes: the Franka's reflexes stop the arm (services.simbot.reflex); off only to
    study a controller as if the arm had none.
    """

    armature: tuple[float, ...] = (0.1,) * 7
    damping: tuple[float, ...] = (1.0,) * 7
    timestep: float = 0.001
    watchdog_s: float = 0.020
    lockstep_timeout_s: float = 2.0
    start_q: tuple[float, ...] = (0.0, -0.7853981634, 0.0, -2.3561944902, 0.0, 1.5707963268,
                                  0.7853981634)
    start_width: float = 0.08
    gripper_state_every: int = 10
    robot: str = "panda"  # the model simulated (shared.robot.ROBOT_MODELS)
    reflexes: bool = True

    def __post_init__(self) -> None:
        for name in ("armature", "damping", "start_q"):
            value = getattr(self, name)
            _require(len(value) == 7, name, value, "needs 7 values")
        _require(min(self.armature) >= 0, "armature", self.armature, "must be >= 0")
        _require(min(self.damping) >= 0, "damping", self.damping, "must be >= 0")
        _require(0 < self.timestep <= 0.005, "timestep", self.timestep, "must be in (0, 5 ms]")
        _require(self.watchdog_s > 0, "watchdog_s", self.watchdog_s, "must be > 0")
        _require(0 <= self.start_width <= 0.08, "start_width", self.start_width, "in [0, 0.08]")
        _require(self.gripper_state_every >= 1, "gripper_state_every", self.gripper_state_every,
                 ">= 1")
        _require(self.robot in ("panda", "fr3"), "robot", self.robot, "is panda or fr3")

def load_simbot_params(path: str | Path | None = None) -> SimbotParams:
    """Simbot parameters from a TOML file's [simbot] table, or the defaults."""
    if path is None:
        return SimbotParams()
    data = read_toml(path, "simbot config")
    return build(SimbotParams, data.get("simbot", {}), "simbot")
