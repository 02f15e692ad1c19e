"""Fuzzing the configuration loaders: each returns valid parameters or a ConfigError.

Bus files (shared/bus.py load_bus_config), profiles and their command-line overrides
(shared/params/ load_profile, parse_override), simbot parameter files
(load_simbot_params) and the object catalog (shared/catalog.py load_catalog): the shipped
files with a value changed to another TOML type, NaN, inf or a huge number, a key taken
out or added, the text damaged, or bytes that are not text at all.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math

import numpy as np
import pytest
import tomllib
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.bus import BusConfig, load_bus_config
from shared.catalog import CATALOG_PATH, load_catalog
from shared.params import (
    CONFIG_DIR,
    PROFILE_DIR,
    ConfigError,
    Profile,
    SimbotParams,
    load_profile,
    load_simbot_params,
    parse_override,
)
from shared.topics import Topics
from tests.fuzzing import FUZZ, NUMPY_RAISE, damaged

CONFIGS = settings(FUZZ, max_examples=50)

# --- TOML text ----------------------------------------------------------------------------

text = st.text(st.characters(blacklist_categories=("Cs",)), max_size=12)
toml_scalars = (st.booleans() | st.integers(-2**63, 2**63 - 1)
                | st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 0.0])
                | st.floats() | text
                | st.sampled_from([datetime.date(2026, 1, 1), datetime.time(7, 30),
                                   datetime.datetime(2026, 1, 1, 7, 30)]))
toml_values = st.recursive(
    toml_scalars,
    lambda inner: st.lists(inner, max_size=8) | st.dictionaries(text, inner, max_size=3),
    max_leaves=10)


def toml_value(v) -> str:
    """v as a TOML value (tables inline)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, datetime.date | datetime.time):
        return v.isoformat()
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k), ensure_ascii=False)} = {toml_value(x)}"
                               for k, x in v.items()) + "}"
    raise TypeError(type(v))


def toml_text(data: dict) -> str:
    return "".join(f"{json.dumps(str(k), ensure_ascii=False)} = {toml_value(v)}\n"
                   for k, v in data.items())


def paths_of(data, prefix=()) -> list[tuple]:
    """Every key path in nested TOML data (tables and array items)."""
    out = []
    items = data.items() if isinstance(data, dict) else enumerate(data)
    for k, v in items:
        out.append((*prefix, k))
        if isinstance(v, dict | list) and v:
            out += paths_of(v, (*prefix, k))
    return out


@st.composite
def mutated_data(draw, data: dict) -> dict:
    """A deep copy of `data` with a few changes: a value replaced by any TOML value, a key
    taken out, or a key added."""
    data = json.loads(json.dumps(data))  # a deep copy (the shipped files are plain)
    for _ in range(draw(st.integers(1, 3))):
        if not data:
            data[draw(text)] = draw(toml_values)
            continue
        path = draw(st.sampled_from(paths_of(data)))
        node = data
        for k in path[:-1]:
            node = node[k]
        kind = draw(st.sampled_from(["value", "value", "drop", "add"]))
        if kind == "value":
            node[path[-1]] = draw(toml_values)
        elif kind == "drop" and isinstance(node, dict):
            del node[path[-1]]
        elif isinstance(node, dict):
            node[draw(text)] = draw(toml_values)
    return data


@st.composite
def files(draw, data: dict, text_only: bool = False) -> bytes:
    """The bytes of a config file: `data` changed, maybe its text damaged, or noise
    (text_only: UTF-8 text, damaged or not)."""
    kind = draw(st.sampled_from(["data", "data", "data", "damaged", "noise"]))
    if kind == "noise":
        out = draw(st.binary(max_size=200))
    else:
        out = toml_text(draw(mutated_data(data))).encode()
        if kind == "damaged":
            out = draw(damaged(out))
    return out.decode("utf-8", "replace").encode() if text_only else out


def shipped(path) -> dict:
    return tomllib.loads(path.read_text())


# --- what loads must be valid -------------------------------------------------------------

def assert_finite(obj) -> None:
    """Every number in a parameter dataclass is finite."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        values = v if isinstance(v, tuple) else (v,)
        for x in values:
            if dataclasses.is_dataclass(x):
                assert_finite(x)
            elif isinstance(x, tuple):
                assert all(math.isfinite(y) for y in x)
            elif isinstance(x, float):
                assert math.isfinite(x)


def loads_or_refuses(load, path):
    with np.errstate(**NUMPY_RAISE):
        try:
            return load(path)
        except ConfigError as exc:
            assert str(exc)
            return None


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("configs")
    # A profile may extend the shipped one, found beside it.
    (path / "authoritative.toml").write_text((PROFILE_DIR / "authoritative.toml").read_text())
    return path


BUS_FILES = sorted((CONFIG_DIR / "zenoh").glob("*.toml"))


@CONFIGS
@given(data=st.data())
def test_a_bus_file_loads_or_raises_a_config_error(folder, data):
    path = folder / "bus.toml"
    path.write_bytes(data.draw(files(shipped(data.draw(st.sampled_from(BUS_FILES))))))
    cfg = loads_or_refuses(load_bus_config, path)
    if cfg is not None:
        assert isinstance(cfg, BusConfig) and cfg.mode in ("peer", "client", "router")
        assert all(isinstance(e, str) and "/" in e for e in cfg.listen + cfg.connect)
        Topics(cfg.prefix)


@CONFIGS
@given(data=st.data())
def test_a_profile_loads_or_raises_a_config_error(folder, data):
    base = shipped(PROFILE_DIR / data.draw(st.sampled_from(["authoritative.toml",
                                                            "cooperative.toml"])))
    path = folder / "mine.toml"
    path.write_bytes(data.draw(files(base)))
    profile = loads_or_refuses(load_profile, path)
    if profile is not None:
        assert isinstance(profile, Profile)
        assert_finite(profile)


@CONFIGS
@given(override=st.text(max_size=40) | st.tuples(
    st.sampled_from(["controller.alpha", "controller.spring_main.k", "controller.repulsors",
                     "controller.joint_damping.max_torque", "gripper.max_backoffs",
                     "controller", "name", "controller.spring_main", "replan.stiffness"]),
    st.sampled_from(["1", "-1", "inf", "nan", "1e400", "[1, 2]", "{k = 1}", "'x'", "true",
                     "", "[[", "1979-05-27", "0x10", "[]"])).map("=".join))
def test_a_command_line_override_gives_a_profile_or_a_config_error(override):
    with np.errstate(**NUMPY_RAISE):
        try:
            key, value = parse_override(override)
            profile = load_profile(overrides={key: value})
        except ConfigError as exc:
            assert str(exc)
            return
    assert_finite(profile)


@CONFIGS
@given(data=st.data())
def test_simbot_parameters_load_or_raise_a_config_error(folder, data):
    path = folder / "simbot.toml"
    base = {"simbot": {k: list(v) if isinstance(v, tuple) else v
                       for k, v in dataclasses.asdict(SimbotParams()).items()}}
    path.write_bytes(data.draw(files(base)))
    params = loads_or_refuses(load_simbot_params, path)
    if params is not None:
        assert isinstance(params, SimbotParams)
        assert_finite(params)


@CONFIGS
@given(data=st.data())
def test_the_object_catalog_loads_or_raises_a_config_error(folder, data):
    path = folder / "objects.toml"
    path.write_bytes(data.draw(files(shipped(CATALOG_PATH), text_only=True)))
    catalog = loads_or_refuses(load_catalog, path)
    if catalog is not None:
        with np.errstate(**NUMPY_RAISE):
            for obj in catalog.values():
                assert_finite(obj)
                assert np.isfinite(obj.grasp_in_palm()).all()


def test_a_catalog_that_is_not_text_is_a_config_error(folder):
    path = folder / "binary-objects.toml"
    path.write_bytes(b"\x80\xff not text")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_catalog(path)


def test_a_topic_prefix_ending_in_a_newline_is_refused(folder):
    path = folder / "newline.toml"
    path.write_text('[bus]\nprefix = "handover/lab\\n"\n')
    with pytest.raises(ConfigError, match="prefix"):
        load_bus_config(path)


def test_a_file_that_is_not_text_is_a_config_error_naming_it(folder):
    path = folder / "binary.toml"
    path.write_bytes(b"[bus]\nmode = \"\xff\"\n")
    for load in (load_bus_config, load_profile, load_simbot_params):
        with pytest.raises(ConfigError, match="binary.toml"):
            load(path)


def test_a_missing_or_unreadable_file_is_a_config_error(folder):
    for load in (load_bus_config, load_profile, load_simbot_params, load_catalog):
        with pytest.raises(ConfigError):
            load(folder / "nothing-here.toml")
        with pytest.raises(ConfigError):
            load(folder)  # a directory
