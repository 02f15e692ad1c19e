"""Grasps generated from an object's shape (shared.grasp_candidates, shared.shapes,
shared.generated_grasps): known answers on primitives, meshes repaired or refused, the
person's hand kept clear, and the catalog's objects without a written grasp."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from shared.catalog import GRASPS_ENV, load_catalog
from shared.grasp_candidates import GraspGenParams, generate
from shared.hand_model import FINGER_RADIUS, open_hand_offsets
from shared.params import ConfigError
from shared.shapes import Shape, convex_parts, load_mesh

NO_HAND = np.zeros((0, 3))
PALM_BELOW = np.array([0.0, 0.0, 1.0])  # the palm under the object, its normal up
DOWN = np.array([0.0, 0.0, -1.0])
QUICK = GraspGenParams(samples=200)


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    """Every test generates afresh (no grasp kept from another run or checkout)."""
    monkeypatch.setenv("HANDOVER_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv(GRASPS_ENV, raising=False)


def best(shape: Shape, palm_normal=PALM_BELOW, params=QUICK):
    found = generate(shape.surface(), NO_HAND, 0.0, palm_normal, params)
    assert found, f"no grasp for {shape}"
    return found[0]


def test_a_box_is_grasped_across_its_only_narrow_side_centred_on_the_faces():
    grasp = best(Shape("box", (0.025, 0.08, 0.05)))  # 5 x 16 x 10 cm: only 5 cm fits
    assert abs(abs(grasp.pose[0, 1]) - 1.0) < 1e-6  # the fingers close along x
    assert grasp.width == pytest.approx(0.05, abs=1e-4)
    assert abs(grasp.pose[1, 3]) < 0.01  # centred along the 16 cm
    assert grasp.parts[0] == pytest.approx(1.0)  # both pads wholly on a face
    assert grasp.pose[:3, 2] @ DOWN > 0.99  # from above: the side away from the palm


def test_a_cylinder_is_grasped_across_its_axis_through_it():
    grasp = best(Shape("cylinder", (0.025, 0.06)), palm_normal=np.array([1.0, 0.0, 0.0]))
    y, tcp = grasp.pose[:3, 1], grasp.pose[:3, 3]
    assert abs(y[2]) < 0.05  # the finger axis is across the cylinder's (z) axis
    assert math.hypot(tcp[0], tcp[1]) < 0.002  # and passes through it
    assert grasp.width == pytest.approx(0.05, abs=1e-3)


def test_a_disc_wider_than_the_hand_is_grasped_across_its_thickness():
    grasp = best(Shape("cylinder", (0.06, 0.012)), palm_normal=np.array([0.0, 0.0, 1.0]))
    assert abs(grasp.pose[2, 1]) > 0.99 and grasp.width == pytest.approx(0.024, abs=1e-3)


def test_a_sphere_is_grasped_through_its_centre():
    grasp = best(Shape("sphere", (0.03,)))
    assert np.linalg.norm(grasp.pose[:3, 3]) < 0.004
    assert grasp.width == pytest.approx(0.06, abs=1.5e-3)


def test_nothing_wider_than_the_opening_is_offered():
    assert generate(Shape("box", (0.05, 0.05, 0.05)).surface(), NO_HAND, 0.0, PALM_BELOW,
                    QUICK) == []


def test_the_grasp_keeps_the_open_hand_off_the_persons_hand():
    """A box standing on the open palm: every candidate keeps the robot's open hand at
    least hand_clearance from the person's digits and palm, and comes from above."""
    in_palm = np.eye(4)
    in_palm[2, 3] = 0.055
    palm_to_object = np.linalg.inv(in_palm)
    hand = open_hand_offsets() @ palm_to_object[:3, :3].T + palm_to_object[:3, 3]
    found = generate(Shape("box", (0.025, 0.08, 0.05)).surface(), hand, FINGER_RADIUS,
                     np.array([0.0, 0.0, 1.0]), QUICK)
    assert found
    assert min(c.clearance for c in found) >= QUICK.hand_clearance
    # the fingers' tips stay above the palm: nothing reaches under the object
    assert found[0].pose[:3, 2] @ DOWN > 0.99


def test_a_pen_lying_on_the_palm_is_grasped_only_where_it_passes_the_hand():
    """A pen across the open palm, its middle on it: every candidate keeps 2 cm from the
    person's hand, so each holds the pen beyond the hand's edges."""
    in_palm = np.eye(4)
    in_palm[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]  # along palm y
    in_palm[2, 3] = 0.007
    palm_to_object = np.linalg.inv(in_palm)
    hand = open_hand_offsets() @ palm_to_object[:3, :3].T + palm_to_object[:3, 3]
    found = generate(Shape("cylinder", (0.006, 0.1)).surface(), hand, FINGER_RADIUS,
                     palm_to_object[:3, :3] @ np.array([0.0, 0.0, 1.0]), QUICK)
    assert found
    assert min(c.clearance for c in found) >= QUICK.hand_clearance
    hand_span = hand[:, 2].min() - FINGER_RADIUS, hand[:, 2].max() + FINGER_RADIUS
    assert all(not hand_span[0] < c.pose[2, 3] < hand_span[1] for c in found)


def _box_stl(path: Path, drop_faces: int = 0) -> Path:
    mesh = trimesh.creation.box(extents=[0.04, 0.06, 0.1])
    mesh.update_faces(np.arange(drop_faces, len(mesh.faces)))
    mesh.export(path)
    return path


def test_a_mesh_with_a_one_triangle_hole_is_repaired(tmp_path):
    mesh = load_mesh(_box_stl(tmp_path / "holed.stl", drop_faces=1))
    assert mesh.is_watertight and mesh.volume == pytest.approx(0.04 * 0.06 * 0.1, rel=1e-6)


def test_a_mesh_with_an_open_end_is_refused_naming_the_hole(tmp_path):
    cup = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=32)
    cap = np.abs(cup.face_normals[:, 2]) > 0.99
    top = cap & (cup.triangles_center[:, 2] > 0)
    cup.update_faces(np.flatnonzero(~top))
    cup.export(tmp_path / "open.stl")
    with pytest.raises(ConfigError, match=r"not a closed surface after repair \(32 edges"):
        load_mesh(tmp_path / "open.stl")


def test_a_mesh_in_millimetres_is_refused_with_the_scale_to_set(tmp_path):
    mesh = trimesh.creation.box(extents=[40.0, 60.0, 100.0])
    mesh.export(tmp_path / "mm.stl")
    with pytest.raises(ConfigError, match="scale = 0.001"):
        load_mesh(tmp_path / "mm.stl")
    assert load_mesh(tmp_path / "mm.stl", 0.001).extents == pytest.approx([0.04, 0.06, 0.1])


def test_a_primitive_too_large_or_not_finite_is_refused_naming_its_size():
    # A fuzzed catalog's 9e10 m marker reached trimesh, whose vertices overflowed.
    for size, why in (((9.2e10, 0.065), "m across, more than 0.6 m"),
                      ((0.31, 0.065), "0.62 m across"),
                      ((float("nan"), 0.065), "positive half sizes"),
                      ((float("inf"), 0.065), "positive half sizes")):
        with pytest.raises(ConfigError, match=why):
            Shape("cylinder", size)
    assert Shape("cylinder", (0.3, 0.065)).size == (0.3, 0.065)  # 0.6 m across: kept


def _ell_prism() -> trimesh.Trimesh:
    """An L (6 x 6 cm, 2 cm wide arms) 2 cm thick: a closed concave mesh."""
    outline = np.array([[0, 0], [0.06, 0], [0.06, 0.02], [0.02, 0.02], [0.02, 0.06],
                        [0, 0.06]])
    n = len(outline)
    vertices = np.vstack([np.c_[outline, np.full(n, z)] for z in (-0.01, 0.01)])
    cap = [(0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 5)]  # fans from the inner corner's far end
    faces = [tuple(reversed(f)) for f in cap] + [tuple(v + n for v in f) for f in cap]
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, j + n), (i, j + n, i + n)]
    return trimesh.Trimesh(vertices, np.array(faces), process=True)


def test_a_concave_mesh_becomes_convex_parts_for_the_simulator(tmp_path):
    """An L: MuJoCo would collide its hull (filling the corner); the parts do not."""
    _ell_prism().export(tmp_path / "ell.stl")
    shape = Shape("mesh", mesh=str(tmp_path / "ell.stl"))
    surface = shape.surface()
    assert surface.volume == pytest.approx(0.02 * (0.06 * 0.02 + 0.04 * 0.02), rel=1e-6)
    parts = convex_parts(shape)
    assert len(parts) >= 2
    assert sum(p.volume for p in parts) < 0.9 * surface.convex_hull.volume


CATALOG = """
[pen]
shape = "cylinder"
size = [0.006, 0.07]
mass = 0.015
friction = 0.8
in_palm = { position = [0.0, 0.0, 0.02], rpy = [90.0, 0.0, 0.0] }
"""


def test_an_object_without_a_written_grasp_gets_one_from_its_shape(tmp_path):
    path = tmp_path / "objects.toml"
    path.write_text(CATALOG)
    pen = load_catalog(path)["pen"]
    assert pen.grasp_source == "generated"
    assert pen.grasp_width == pytest.approx(0.012, abs=1e-3)
    grasp = pen.grasp.matrix()
    assert abs(grasp[2, 1]) < 0.05  # across the pen, not along it
    # the open hand lies along the palm's y under the pen: the grasp is toward one end
    assert abs(grasp[2, 3]) > 0.03


def test_a_catalog_grasp_half_written_is_refused(tmp_path):
    path = tmp_path / "objects.toml"
    path.write_text(CATALOG + "grasp_width = 0.012\n")
    with pytest.raises(ConfigError, match="pen: write both grasp and grasp_width"):
        load_catalog(path)


def test_an_unknown_grasp_source_is_refused(monkeypatch):
    monkeypatch.setenv(GRASPS_ENV, "hand-written")
    with pytest.raises(ConfigError, match=r"grasps = 'hand-written'.*HANDOVER_GRASPS"):
        load_catalog()
