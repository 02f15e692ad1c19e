"""The object catalog: what the person hands over, how they hold it, where to grasp it.

Read from `configs/objects.toml` (see the comments there for the frames). Each entry is
validated on load; an unknown object name is refused with the list of known ones. An
object is its shape (a primitive or a mesh: shared.shapes), its mass and how the hand
holds it; its grasp is written by hand or generated from the shape
(shared.generated_grasps). `grasps` chooses: "catalog" (the default) takes a written
grasp where there is one and generates the others; "generated" generates every grasp.
The environment's HANDOVER_GRASPS sets the default for a whole cell (`--grasps`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from shared.geometry import make_pose
from shared.messages import MAX_GRASP_TILT_DEG
from shared.params import CONFIG_DIR, ConfigError, build, read_toml
from shared.robot import FRANKA_HAND
from shared.shapes import Shape

CATALOG_PATH = CONFIG_DIR / "objects.toml"
GRASP_SOURCES = ("catalog", "generated")
GRASPS_ENV = "HANDOVER_GRASPS"


@dataclass(frozen=True)
class Placement:
    """A pose as written in the catalog: position (m) and roll-pitch-yaw (deg)."""

    position: tuple[float, float, float]
    rpy: tuple[float, float, float]

    def matrix(self) -> np.ndarray:
        return make_pose(np.array(self.position), rpy_matrix(*self.rpy))

    @classmethod
    def of(cls, pose: np.ndarray) -> Placement:
        """The placement of a 4x4 pose (roll-pitch-yaw as `rpy_matrix` composes them)."""
        r = pose[:3, :3]
        pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
        roll, yaw = math.atan2(r[2, 1], r[2, 2]), math.atan2(r[1, 0], r[0, 0])
        return cls(tuple(float(v) for v in pose[:3, 3]),
                   tuple(math.degrees(a) for a in (roll, pitch, yaw)))


@dataclass(frozen=True)
class CatalogObject:
    """One object: its geometry (shape: a primitive with MuJoCo half sizes in m, or
    "mesh" with a mesh file and its scale to m), mass (kg), friction, its pose in the palm
    frame, and the grasp: the TCP pose in its own frame and the finger opening when held
    (m), both written or both left out (generated: grasp_source says which). grasp_tilt
    (deg): how far the grasp may tilt about its finger axis and still hold the object the
    same way (the pads stay on the same faces); the controller meets the arm's own tilt
    within it (ControllerParams.grasp_tilt). grasp_depth (m, generated grasps only): how
    far short of the grasp along its approach the closing pads still meet the object;
    the gripper module closes early only within it."""

    name: str
    shape: str
    mass: float
    friction: float
    in_palm: Placement
    size: tuple[float, ...] = ()
    mesh: str = ""
    scale: float = 1.0
    grasp: Placement | None = None
    grasp_width: float | None = None
    grasp_tilt: float = 0.0
    grasp_source: str = "catalog"
    grasp_depth: float | None = None

    def __post_init__(self) -> None:
        try:
            self.geometry()
        except ConfigError as exc:
            raise ConfigError(f"{self.name}.{exc}") from None
        if not 0 < self.mass <= 2.0:
            raise ConfigError(f"{self.name}.mass = {self.mass}: must be in (0, 2] kg")
        if (self.grasp is None) != (self.grasp_width is None):
            raise ConfigError(f"{self.name}: write both grasp and grasp_width, or neither "
                              "(the grasp is then generated from the shape)")
        if self.grasp_width is not None and \
                not 0 < self.grasp_width < FRANKA_HAND.max_width:
            raise ConfigError(f"{self.name}.grasp_width = {self.grasp_width}: the Franka "
                              f"Hand opens to {FRANKA_HAND.max_width} m")
        if not 0 <= self.grasp_tilt <= MAX_GRASP_TILT_DEG:
            raise ConfigError(f"{self.name}.grasp_tilt = {self.grasp_tilt}: must be in "
                              f"[0, {MAX_GRASP_TILT_DEG:g}] degrees")

    def geometry(self) -> Shape:
        return Shape(self.shape, tuple(self.size), self.mesh, self.scale)

    @property
    def has_grasp(self) -> bool:
        return self.grasp is not None

    def grasp_in_palm(self) -> np.ndarray:
        """The grasp (TCP) pose in the palm frame, 4x4."""
        if self.grasp is None:
            raise ConfigError(f"{self.name}: no grasp yet (load_catalog generates it)")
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


def grasp_source(grasps: str | None = None) -> str:
    """`grasps`, or the environment's HANDOVER_GRASPS, or "catalog"; checked."""
    value = grasps if grasps is not None else os.environ.get(GRASPS_ENV, "catalog")
    if value not in GRASP_SOURCES:
        raise ConfigError(f"grasps = {value!r}: one of {list(GRASP_SOURCES)}"
                          + ("" if grasps is not None else f" (from ${GRASPS_ENV})"))
    return value


def load_catalog(path: str | Path = CATALOG_PATH, grasps: str | None = None,
                 ) -> dict[str, CatalogObject]:
    """Every object of the catalog at `path`, each with its grasp (see the module)."""
    source = grasp_source(grasps)
    data = read_toml(path, "object catalog")
    if not data:
        raise ConfigError(f"object catalog {path}: no objects")
    out = {}
    for name, entry in data.items():
        if not isinstance(entry, dict):
            raise ConfigError(f"object catalog: {name} must be a table")
        for made in ("grasp_source", "grasp_depth"):
            if made in entry:
                raise ConfigError(f"object catalog: {name}.{made} is made, not written")
        out[name] = with_grasp(build(CatalogObject, {"name": name, **entry}, name), source)
    return out


def with_grasp(obj: CatalogObject, source: str) -> CatalogObject:
    """`obj` with its written grasp (source "catalog"), or a generated one."""
    if obj.has_grasp and source == "catalog":
        return obj
    from shared.generated_grasps import best_grasp  # the generator's imports: only if used

    best = best_grasp(obj)
    return replace(obj, grasp=Placement.of(best.pose), grasp_width=best.width,
                   grasp_tilt=best.tilt_deg, grasp_source="generated",
                   grasp_depth=best.depth)


def lookup(name: str, catalog: dict[str, CatalogObject] | None = None) -> CatalogObject:
    """The catalog entry `name`, or a ConfigError listing the known objects."""
    catalog = catalog if catalog is not None else load_catalog()
    if name not in catalog:
        raise ConfigError(f"unknown object {name!r} (known: {sorted(catalog)})")
    return catalog[name]
