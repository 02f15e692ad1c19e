"""An object's shape as one closed triangle mesh in the object's own frame: what the grasp
generator samples, whatever the object was described as.

A shape is a primitive in MuJoCo's convention (half sizes; a cylinder's and a capsule's
axis along z) or a mesh file (STL, OBJ, PLY: anything trimesh reads) in metres after
`scale`. A mesh is repaired on load (duplicate vertices merged, degenerate and repeated
faces dropped, normals turned outward, one- and two-triangle holes filled) and refused,
with the reason, when repair cannot make it a closed surface of positive volume: the grasp
generator's inside test and the simulator's mass need one.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from shared.files import cache_dir, write_atomically
from shared.params import CONFIG_DIR, ConfigError

if TYPE_CHECKING:
    import trimesh

MESH_DIR = CONFIG_DIR / "meshes"  # where a catalog's relative mesh paths start
PRIMITIVES = {"box": 3, "capsule": 2, "cylinder": 2, "sphere": 1}  # kind -> size values
ROUND_SECTIONS = 48  # facets around a cylinder's, capsule's or sphere's axis
MAX_EXTENT_M = 0.6  # larger than anything a person hands over: a mesh in mm, not m
CONVEX_THRESHOLD = 0.04  # CoACD's concavity bound: parts within 4 % of the object's size
MAX_CONVEX_PARTS = 16  # MuJoCo collides each part: more costs every physics step


@dataclass(frozen=True)
class Shape:
    """A primitive (`kind`, MuJoCo half sizes `size` in m) or a mesh file (`kind` "mesh",
    `mesh` a path, relative ones under configs/meshes, `scale` to metres)."""

    kind: str
    size: tuple[float, ...] = ()
    mesh: str = ""
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.kind == "mesh":
            if not self.mesh:
                raise ConfigError("mesh = '': a mesh shape needs its file's path")
            if not 0 < self.scale <= 10:
                raise ConfigError(f"scale = {self.scale}: must be in (0, 10]")
            return
        if self.kind not in PRIMITIVES:
            raise ConfigError(f"shape = {self.kind!r}: one of {sorted(PRIMITIVES)} or 'mesh'")
        if len(self.size) != PRIMITIVES[self.kind] \
                or not all(0 < s < math.inf for s in self.size):
            raise ConfigError(f"size = {self.size}: a {self.kind} needs "
                              f"{PRIMITIVES[self.kind]} positive half sizes (m)")
        if 2.0 * max(self.size) > MAX_EXTENT_M:  # as a mesh's (`repaired`)
            raise ConfigError(f"size = {self.size}: {2.0 * max(self.size):.3g} m across, "
                              f"more than {MAX_EXTENT_M} m (half sizes, in m)")

    def path(self) -> Path:
        path = Path(self.mesh)
        return path if path.is_absolute() else MESH_DIR / path

    def surface(self) -> trimesh.Trimesh:
        """The closed surface in the object's frame (a copy: callers may change it)."""
        return _surface(self).copy()


@functools.lru_cache(maxsize=64)
def _surface(shape: Shape) -> trimesh.Trimesh:
    if shape.kind == "mesh":
        return load_mesh(shape.path(), shape.scale)
    return primitive_mesh(shape.kind, shape.size)


def primitive_mesh(kind: str, size: tuple[float, ...]) -> trimesh.Trimesh:
    """A primitive in MuJoCo's convention as a closed mesh, centred on its frame."""
    import trimesh  # only where a surface is made: the catalog loads without it

    if kind == "box":
        return trimesh.creation.box(extents=[2.0 * s for s in size])
    if kind == "cylinder":
        return trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1],
                                         sections=ROUND_SECTIONS)
    if kind == "capsule":  # trimesh's height is between the caps' centres, as MuJoCo's
        return trimesh.creation.capsule(height=2.0 * size[1], radius=size[0],
                                        count=[ROUND_SECTIONS, ROUND_SECTIONS // 2])
    if kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=3, radius=size[0])
    raise ConfigError(f"shape = {kind!r}: one of {sorted(PRIMITIVES)}")


def load_mesh(path: Path, scale: float = 1.0) -> trimesh.Trimesh:
    """Read, scale and repair a mesh file, or refuse it with what is wrong."""
    import trimesh  # only where a surface is made: the catalog loads without it

    if not path.is_file():
        raise ConfigError(f"mesh {path}: no such file")
    try:
        loaded = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # trimesh raises many kinds on a bad file
        raise ConfigError(f"mesh {path}: cannot be read ({exc})") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ConfigError(f"mesh {path}: no triangles in it")
    mesh = loaded.copy()
    mesh.apply_scale(scale)
    return repaired(mesh, str(path))


def repaired(mesh: trimesh.Trimesh, name: str) -> trimesh.Trimesh:
    """`mesh` made a closed outward surface, or a ConfigError naming why it cannot be."""
    import trimesh  # only where a surface is made: the catalog loads without it

    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if not mesh.is_watertight:
        trimesh.repair.fill_holes(mesh)
    if not mesh.is_watertight:
        raise ConfigError(f"mesh {name}: not a closed surface after repair "
                          f"({open_edges(mesh)} edges border a hole): close it in a "
                          "mesh editor, or describe the object with primitives")
    trimesh.repair.fix_normals(mesh)
    if mesh.volume <= 0:
        raise ConfigError(f"mesh {name}: encloses no volume ({mesh.volume:.3g} m^3)")
    extent = float(np.max(mesh.extents))
    if extent > MAX_EXTENT_M:
        raise ConfigError(f"mesh {name}: {extent:.3g} m across, more than {MAX_EXTENT_M} m "
                          "(is it in mm? set scale = 0.001)")
    return mesh


def open_edges(mesh: trimesh.Trimesh) -> int:
    """Edges that only one face uses: the rims of the surface's holes."""
    edges = mesh.edges_sorted
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int(np.sum(counts == 1))


def convex_parts(shape: Shape) -> list[trimesh.Trimesh]:
    """The shape as convex pieces for the simulator (MuJoCo collides a mesh as its convex
    hull): the mesh itself when it is convex, else CoACD's decomposition (seconds: kept
    on disk, keyed by the file's bytes and the scale)."""
    surface = _surface(shape)
    if shape.kind != "mesh" or surface.is_convex:
        return [surface.copy()]
    key = hashlib.sha256(shape.path().read_bytes() + repr(
        (shape.scale, CONVEX_THRESHOLD, MAX_CONVEX_PARTS)).encode()).hexdigest()[:24]
    path = cache_dir("convex") / f"{key}.json"
    try:
        parts = json.loads(path.read_text())
    except (OSError, ValueError):
        parts = _decompose(surface)
        try:
            write_atomically(path, json.dumps(parts))
        except OSError:
            pass  # a read-only cache: decomposed again next time
    import trimesh

    return [trimesh.Trimesh(np.array(v), np.array(f)) for v, f in parts]


def _decompose(surface: trimesh.Trimesh) -> list[tuple[list, list]]:
    import coacd  # only for a concave mesh

    coacd.set_log_level("error")
    mesh = coacd.Mesh(np.asarray(surface.vertices), np.asarray(surface.faces))
    parts = coacd.run_coacd(mesh, threshold=CONVEX_THRESHOLD,
                            max_convex_hull=MAX_CONVEX_PARTS, seed=0)
    return [(np.asarray(v).tolist(), np.asarray(f).tolist()) for v, f in parts]


def main() -> int:
    """Decompose (or find on disk) the convex parts of every catalog object's concave
    mesh: setup runs this, so that no simulator of a first session spends a minute in
    CoACD before it opens its router (the mug: 71 s on the 2-core VM)."""
    import time

    from shared.catalog import CATALOG_PATH, load_catalog

    for obj in load_catalog(CATALOG_PATH, "catalog").values():
        if obj.shape != "mesh":
            continue
        t0 = time.perf_counter()
        parts = convex_parts(obj.geometry())
        print(f"{obj.name}: {len(parts)} convex part(s) ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
