"""The object catalog: the paper's four objects, each graspable as the catalog says."""

from __future__ import annotations

import numpy as np
import pytest

from shared.catalog import CATALOG_PATH, load_catalog, lookup
from shared.params import ConfigError

PAPER_OBJECTS = {"cardboard_box", "banana", "spoon", "plastic_cup"}


@pytest.fixture(scope="module")
def catalog():
    return load_catalog()


def test_the_catalog_holds_the_papers_four_objects(catalog):
    assert PAPER_OBJECTS <= set(catalog)


@pytest.mark.parametrize("name", sorted(PAPER_OBJECTS))
def test_the_fingers_close_across_the_dimension_the_catalog_names(catalog, name):
    obj = catalog[name]
    grasp = obj.grasp.matrix()  # TCP in the object frame
    finger_axis, approach = grasp[:3, 1], grasp[:3, 2]
    if obj.shape == "box":
        axis = int(np.argmax(np.abs(finger_axis)))
        assert abs(finger_axis[axis]) > 0.999, "fingers must close along a box face normal"
        assert 2 * obj.size[axis] == pytest.approx(obj.grasp_width)
    else:  # capsule, cylinder: across the diameter, perpendicular to the object's axis
        assert abs(finger_axis[2]) < 1e-9
        assert 2 * obj.size[0] == pytest.approx(obj.grasp_width)
    # The gripper comes from outside the hand: its approach axis points toward the palm.
    in_palm = obj.grasp_in_palm()
    assert in_palm[:3, 2] @ np.array([0.0, 0.0, 1.0]) < -0.5
    assert np.linalg.norm(approach) == pytest.approx(1.0)


def test_an_unknown_object_is_refused_with_the_known_ones(catalog):
    with pytest.raises(ConfigError, match=r"unknown object 'teapot' \(known: \["):
        lookup("teapot", catalog)


def test_a_bad_entry_is_refused_with_its_key(tmp_path):
    text = CATALOG_PATH.read_text() + '\n[anvil]\nshape = "box"\nsize = [0.1, 0.1]\n' \
        'mass = 50.0\nfriction = 1.0\ngrasp_width = 0.2\n' \
        'in_palm = { position = [0, 0, 0], rpy = [0, 0, 0] }\n' \
        'grasp = { position = [0, 0, 0], rpy = [0, 0, 0] }\n'
    path = tmp_path / "objects.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="anvil.size"):
        load_catalog(path)


def test_adding_an_object_needs_only_the_catalog(tmp_path):
    path = tmp_path / "objects.toml"
    path.write_text(CATALOG_PATH.read_text() + '\n[golf_ball]\nshape = "capsule"\n'
                    'size = [0.033, 0.0001]\nmass = 0.058\nfriction = 0.9\n'
                    'grasp_width = 0.066\n'
                    'in_palm = { position = [0, 0, 0.04], rpy = [0, 0, 0] }\n'
                    'grasp = { position = [0, 0, 0], rpy = [180, 0, 0] }\n')
    assert lookup("golf_ball", load_catalog(path)).grasp_width == 0.066
