#!/usr/bin/env python3
"""Makes the wide object set's meshes (configs/meshes/*.stl) from primitives, so that
anyone can see how they were made and make them again: a mug with a handle and a bowl,
both hollow, in metres, each frame at the object's centre with z up. The project made
them; they are CC0 (configs/meshes/NOTICE). Needs trimesh and manifold3d (booleans):
`pip install manifold3d`."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh

OUT = Path(__file__).resolve().parent.parent / "configs" / "meshes"
SECTIONS = 40


def mug() -> trimesh.Trimesh:
    """8 cm across, 9 cm high, 4.5 mm walls, a 6 mm bottom; a handle 1.2 cm thick."""
    height, outer, wall, floor = 0.09, 0.04, 0.0045, 0.006
    body = trimesh.creation.cylinder(radius=outer, height=height, sections=SECTIONS)
    hollow = trimesh.creation.cylinder(radius=outer - wall, height=height, sections=SECTIONS)
    hollow.apply_translation([0.0, 0.0, floor])
    handle = trimesh.creation.torus(major_radius=0.026, minor_radius=0.006,
                                    major_sections=SECTIONS, minor_sections=12)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation([outer + 0.004, 0.0, 0.0])
    outside = trimesh.creation.box(extents=[0.06, 0.04, 0.08])
    outside.apply_translation([outer + 0.03, 0.0, 0.0])
    handle = trimesh.boolean.intersection([handle, outside], engine="manifold")
    shell = trimesh.boolean.difference([body, hollow], engine="manifold")
    return trimesh.boolean.union([shell, handle], engine="manifold")


def bowl() -> trimesh.Trimesh:
    """A half sphere 13 cm across, 5 mm thick, rim up; its frame at the rim's centre."""
    outer, wall = 0.065, 0.005
    ball = trimesh.creation.icosphere(subdivisions=3, radius=outer)
    inner = trimesh.creation.icosphere(subdivisions=3, radius=outer - wall)
    below = trimesh.creation.box(extents=[0.2, 0.2, 0.1])
    below.apply_translation([0.0, 0.0, -0.05])
    shell = trimesh.boolean.difference([ball, inner], engine="manifold")
    return trimesh.boolean.intersection([shell, below], engine="manifold")


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    for name, make in (("mug", mug), ("bowl", bowl)):
        mesh = make()
        if not mesh.is_watertight:
            print(f"{name}: not watertight", file=sys.stderr)
            return 1
        mesh.export(OUT / f"{name}.stl")
        print(f"{OUT / (name + '.stl')}: {len(mesh.faces)} faces, "
              f"{mesh.volume * 1e6:.1f} cm^3, extents {np.round(mesh.extents, 4)} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
