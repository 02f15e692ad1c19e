"""The object catalog: what the person hands over, how they hold it, where to grasp it.

Read from `configs/objects.toml` (see the comments there for the frames). Each entry is
validated on load; an unknown object name is refused with the list of known ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.geometry import make_pose
from shared.messages import MAX_GRASP_TILT_DEG
from shared.params import CONFIG_DIR, ConfigError, build, read_toml
from shared.robot import FRANKA_HAND

CATALOG_PATH = CONFIG_DIR / "objects.toml"
SHAPES = {"box": 3, "capsule": 2, "cylinder": 2}  # shape -> number of size values


@dataclass(frozen=True)
class Placement:
    """A pose as written in the catalog: position (m) and roll-pitch-yaw (deg)."""

    position: tuple[float, float, float]
    rpy: tuple[float, float, float]

    def matrix(self) -> np.ndarray:
        return make_pose(np.array(self.position), rpy_matrix(*self.rpy))


@dataclass(frozen=True)
class CatalogObject:
    """One object: MuJoCo geometry (shape, half sizes in m), mass (kg), friction, the
    finger opening when held (m), its pose in the palm frame and the grasp (TCP) pose in
    its own frame. grasp_tilt (deg): how far the grasp may tilt about its finger axis and
    still hold the object the same way (the pads stay on the same faces); the controller
    meets the arm's own tilt within it (ControllerParams.grasp_tilt)."""

    name: str
    shape: str
    size: tuple[float, ...]
    mass: float
    friction: float
    grasp_width: float
    in_palm: Placement
    grasp: Placement
    grasp_tilt: float = 0.0

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ConfigError(f"{self.name}.shape = {self.shape!r}: one of {sorted(SHAPES)}")
        if len(self.size) != SHAPES[self.shape] or min(self.size) <= 0:
            raise ConfigError(f"{self.name}.size = {self.size}: {self.shape} needs "
                              f"{SHAPES[self.shape]} positive half sizes")
        if not 0 < self.mass <= 2.0:
            raise ConfigError(f"{self.name}.mass = {self.mass}: must be in (0, 2] kg")
        if not 0 < self.grasp_width < FRANKA_HAND.max_width:
            raise ConfigError(f"{self.name}.grasp_width = {self.grasp_width}: the Franka "
                              f"Hand opens to {FRANKA_HAND.max_width} m")
        if not 0 <= self.grasp_tilt <= MAX_GRASP_TILT_DEG:
            raise ConfigError(f"{self.name}.grasp_tilt = {self.grasp_tilt}: must be in "
                              f"[0, {MAX_GRASP_TILT_DEG:g}] degrees")

    def grasp_in_palm(self) -> np.ndarray:
        """The grasp (TCP) pose in the palm frame, 4x4."""
        return self.in_palm.matrix() @ self.grasp.matrix()


def rpy_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), angles in degrees."""
    r, p, y = (math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg))
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), \
        math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def load_catalog(path: str | Path = CATALOG_PATH) -> dict[str, CatalogObject]:
    data = read_toml(path, "object catalog")
    if not data:
        raise ConfigError(f"object catalog {path}: no objects")
    out = {}
    for name, entry in data.items():
        if not isinstance(entry, dict):
            raise ConfigError(f"object catalog: {name} must be a table")
        out[name] = build(CatalogObject, {"name": name, **entry}, name)
    return out


def lookup(name: str, catalog: dict[str, CatalogObject] | None = None) -> CatalogObject:
    """The catalog entry `name`, or a ConfigError listing the known objects."""
    catalog = catalog if catalog is not None else load_catalog()
    if name not in catalog:
        raise ConfigError(f"unknown object {name!r} (known: {sorted(catalog)})")
    return catalog[name]
