"""A catalog object's grasp, generated from its shape (shared.grasp_candidates) as the
person offers it: the open hand of shared.hand_model holding the object at its `in_palm`
pose, palm up in front of the robot (OFFERED_PALM), the robot at its start joints.

Generating takes seconds, so the best grasp is kept on disk, keyed by everything it
depends on (the object's geometry and hold, the mesh file's bytes, the generator's
parameters and version): every service and bench worker of a cell reads the same one.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from shared.files import cache_dir, write_atomically
from shared.grasp_candidates import (
    DEFAULT_PARAMS,
    GraspCandidate,
    GraspChoices,
    GraspGenParams,
    approach_depth,
    diverse,
    generate,
)
from shared.params import ConfigError, SimbotParams

if TYPE_CHECKING:
    from shared.catalog import CatalogObject

# The sources whose code decides a grasp: a change to any makes every cache entry stale.
GENERATOR_SOURCES = ("grasp_candidates.py", "shapes.py", "generated_grasps.py",
                     "hand_model.py")


def best_grasp(obj: CatalogObject, params: GraspGenParams = DEFAULT_PARAMS,
               ) -> GraspCandidate:
    """The best generated grasp of `obj` (from the cache when it was made before), or a
    ConfigError when no two-finger grasp of the Franka Hand fits it."""
    return _generated(obj, params)[0]


def considered(obj: CatalogObject, params: GraspGenParams = DEFAULT_PARAMS,
               ) -> list[tuple[np.ndarray, float]]:
    """The candidates kept (TCP pose in the object's frame, score as offered), best
    first: what the recording shows beside the chosen grasp."""
    return [(c.pose, c.score) for c in _generated(obj, params)[1]]


def choices(obj: CatalogObject, params: GraspGenParams = DEFAULT_PARAMS) -> GraspChoices:
    """The candidates kept, for the headset bridge to choose among as the person turns
    the object (the first is `best_grasp`)."""
    _, kept, robot_tcp = _generated(obj, params)
    weights = np.asarray(params.weights)
    wrist = float(weights[-1] / weights.sum())
    return GraspChoices(np.array([c.pose for c in kept]), np.array([c.width for c in kept]),
                        np.array([c.depth for c in kept]),
                        np.array([c.tilt_deg for c in kept]),
                        np.array([c.score - wrist * c.parts[-1] for c in kept]), wrist,
                        robot_tcp)


# Kept per object: different enough grasps (shared.grasp_candidates.diverse) to choose
# among when the object turns, and shown in the recording.
CONSIDERED = 24
_MADE: dict[str, tuple] = {}  # this process's, by key: a bench loads the catalog per trial


def _generated(obj: CatalogObject, params: GraspGenParams) -> tuple:
    """(the best candidate, the CONSIDERED kept, each with its depth, the robot's start
    TCP orientation in the base frame), made or read: a reader of the cache needs no
    kinematics."""
    key = _key(obj, params)
    if key in _MADE:
        return _MADE[key]
    path = cache_dir("grasps") / f"{key}.json"
    made = _read(path)
    if made is None:
        found = candidates(obj, params)
        if not found:
            raise ConfigError(f"{obj.name}: no two-finger grasp fits it (none of its "
                              f"antipodal pairs is within {params.max_width * 100:.0f} cm "
                              "with the open hand clear of the object and of the person's "
                              "hand)")
        surface = obj.geometry().surface()
        kept = [replace(c, depth=approach_depth(surface, c.pose))
                for c in diverse(found, CONSIDERED)]
        made = (kept[0], kept, _start_tcp_rotation())
        _write(path, *made[1:])
    _MADE[key] = made
    return made


def candidates(obj: CatalogObject, params: GraspGenParams = DEFAULT_PARAMS,
               ) -> list[GraspCandidate]:
    """Every grasp candidate of `obj`, best first, as the person offers it."""
    from shared.hand_model import FINGER_RADIUS, OFFERED_PALM, open_hand_offsets

    palm_to_object = np.linalg.inv(obj.in_palm.matrix())
    hand = open_hand_offsets() @ palm_to_object[:3, :3].T + palm_to_object[:3, 3]
    palm_normal = palm_to_object[:3, :3] @ np.array([0.0, 0.0, 1.0])
    object_in_base = OFFERED_PALM @ obj.in_palm.matrix()
    robot_tcp = object_in_base[:3, :3].T @ _start_tcp_rotation()
    return generate(obj.geometry().surface(), hand, FINGER_RADIUS, palm_normal, params,
                    robot_tcp)


@functools.cache
def _start_tcp_rotation() -> np.ndarray:
    """The Panda's TCP orientation (base frame) at simbot's start joints."""
    from shared.kinematics import FrankaKinematics

    kin = FrankaKinematics()
    tcp, _, _ = kin.update(np.array(SimbotParams().start_q), 0.08)
    return tcp[:3, :3].copy()


@functools.cache
def _code_version() -> str:
    here = Path(__file__).resolve().parent
    return hashlib.sha256(b"".join((here / name).read_bytes()
                                   for name in GENERATOR_SOURCES)).hexdigest()[:16]


def _key(obj: CatalogObject, params: GraspGenParams) -> str:
    described = {"code": _code_version(), "params": repr(params),
                 "start_q": list(SimbotParams().start_q),
                 "shape": obj.shape, "size": list(obj.size), "scale": obj.scale,
                 "in_palm": [list(obj.in_palm.position), list(obj.in_palm.rpy)]}
    if obj.shape == "mesh":
        described["mesh"] = hashlib.sha256(obj.geometry().path().read_bytes()).hexdigest()
    text = json.dumps(described, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _read(path: Path) -> tuple | None:
    try:
        data = json.loads(path.read_text())
        kept = [GraspCandidate(np.array(c["pose"]), c["width"], c["score"],
                               tuple(c["parts"]), c["clearance"], c["tilt_deg"], c["depth"])
                for c in data["kept"]]
        return (kept[0], kept, np.array(data["robot_tcp"]).reshape(3, 3)) if kept else None
    except (OSError, ValueError, KeyError, TypeError):
        return None  # not made yet, or unreadable: made again


def _write(path: Path, kept: list[GraspCandidate], robot_tcp: np.ndarray) -> None:
    data = {"robot_tcp": robot_tcp.tolist(),
            "kept": [{"pose": c.pose.tolist(), "width": c.width, "score": c.score,
                      "parts": list(c.parts), "clearance": c.clearance,
                      "tilt_deg": c.tilt_deg, "depth": c.depth} for c in kept]}
    try:
        write_atomically(path, json.dumps(data))  # a reader sees the whole entry or none
    except OSError:
        pass  # a read-only home: generated again next time, nothing lost


def main() -> int:
    """Generate (or check in the cache) every catalog object's grasp: setup runs this, so
    that no service of a first session waits seconds for one."""
    import time

    from shared.catalog import CATALOG_PATH, load_catalog, with_grasp

    for obj in load_catalog(CATALOG_PATH, "catalog").values():
        t0 = time.perf_counter()
        made = with_grasp(obj, "generated")
        print(f"{obj.name}: {'generated' if obj.grasp_source == 'generated' else 'written'} "
              "grasp; generated "
              f"{made.grasp_width * 100:.1f} cm wide, tilt {made.grasp_tilt:.0f} deg, "
              f"{made.grasp_depth * 100:.1f} cm deep ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
