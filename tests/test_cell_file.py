"""Cell files (configs/cells/*.toml, handover/cell.py): what they say, and the errors that
name what is wrong in one."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import tomllib

from handover.cell import (
    CELL_DIR,
    MACHINES,
    known_cells,
    load_cell,
    parse_cell,
    plan,
)
from handover.procs import RECORDER_GRACE_S
from shared.params import ConfigError

CELLS = ("sim", "robot-laptop", "demo", "reach", "bench-realtime", "bench-headset")

SMALL = """
[cell]
about = "a robot and a recorder"

[params]
endpoint = "the router's endpoint"
timing = "lockstep or realtime"
sets = "--set flags"
port = "a port on loopback"
record = "record the session"
web = "serve the page here"

[flags]
client = ["--mode", "client", "--connect", "{endpoint}"]

[[node]]
name = "robot"
module = "handover.hosted"
machine = "robot"
args = ["--timing", "{timing}", "{sets}",
        { when = "timing=lockstep", args = ["--wait-for", "recorder"] },
        { when = "web", args = ["--web", "127.0.0.1:{port}"] }]

[[node]]
name = "recorder"
module = "services.recorder.service"
machine = "laptop"
when = ["record", "!web"]
grace_s = 60.0
args = ["{client}", "--timing", "{timing}"]
"""

VALUES = {"endpoint": "tcp/127.0.0.1:7447", "timing": "lockstep", "sets": ["--set=a=1"],
          "port": 8080, "record": True, "web": None}


def small(**edits) -> dict:
    """SMALL's data, with keys of its first node replaced (None: removed)."""
    data = tomllib.loads(SMALL)
    for key, value in edits.items():
        if value is None:
            data["node"][0].pop(key)
        else:
            data["node"][0][key] = value
    return data


def test_every_cell_of_the_project_loads_and_names_modules_that_exist():
    assert set(CELLS) <= set(known_cells())
    for name in known_cells():
        cell = load_cell(name)
        for node in cell.nodes:
            assert node.machine in MACHINES
            assert importlib.util.find_spec(node.module) is not None, (name, node.module)


@pytest.mark.parametrize("name", ["sim", "robot-laptop", "demo"])
def test_the_recorder_may_take_as_long_as_it_needs_to_close_its_file(name):
    graces = [n.grace_s for n in load_cell(name).nodes if n.name == "recorder"]
    assert graces and all(g == RECORDER_GRACE_S for g in graces)


def test_arguments_splice_lists_fill_placeholders_and_follow_conditions():
    cell = parse_cell(tomllib.loads(SMALL), "small")
    robot, recorder = plan(cell, VALUES)
    assert robot.argv == ("--timing", "lockstep", "--set=a=1", "--wait-for", "recorder")
    assert recorder.argv == ("--mode", "client", "--connect", "tcp/127.0.0.1:7447",
                             "--timing", "lockstep")
    assert (recorder.machine, recorder.grace_s, robot.grace_s) == ("laptop", 60.0, 5.0)
    realtime = plan(cell, {**VALUES, "timing": "realtime", "sets": [], "web": "yes"})
    assert [n.name for n in realtime] == ["robot"]  # the recorder: only without a page
    assert realtime[0].argv == ("--timing", "realtime", "--web", "127.0.0.1:8080")


def test_a_machine_starts_its_own_nodes_in_the_files_order():
    cell = load_cell("robot-laptop")
    names = [n.name for n in cell.nodes]
    values = {p: None for p in cell.params} | {
        "robot_bus": ["--bus", "r.toml"], "bus": ["--bus", "b.toml"], "robot": "panda",
        "profile": "authoritative", "controller": "standalone", "rt_priority": 80,
        "object": "spoon", "udp": "0.0.0.0:5005", "record": True, "recording": "s.rrd"}
    robot = [n.name for n in plan(cell, values, "robot")]
    laptop = [n.name for n in plan(cell, values, "laptop")]
    assert robot == ["simbot", "controller", "gripper", "recorder"]
    assert laptop == ["bridge", "recorder"]
    assert robot == sorted(robot, key=names.index)  # the robot first, the recorder last
    with pytest.raises(ConfigError, match="two nodes named 'recorder'"):
        plan(cell, values)  # both machines' recorders on one
    with pytest.raises(ConfigError, match="unknown machine 'desk'"):
        plan(cell, values, "desk")


@pytest.mark.parametrize("edits, named", [
    ({"modle": "x"}, r"node\[0\] \(robot\)\.modle: unknown key"),
    ({"module": None}, r"node\[0\] \(robot\)\.module: missing"),
    ({"machine": "desk"}, r"machine = 'desk': unknown machine"),
    ({"module": "handover hosted"}, r"module = 'handover hosted': a dotted module name"),
    ({"name": "Robot!"}, r"name = 'Robot!'"),
    ({"grace_s": 0}, r"grace_s = 0"),
    ({"when": "recrod"}, r"when = 'recrod': unknown parameter 'recrod'"),
    ({"when": "!web=x"}, r"!name or name=text, not both"),
    ({"args": ["{timnig}"]}, r"args\[0\] = '\{timnig\}': unknown placeholder \{timnig\}"),
    ({"args": ["--x={client}"]}, r"the flags \{client\} stand alone"),
    ({"args": ["{timing"]}, r"an unmatched brace"),
    ({"args": [3]}, r"args\[0\]: expected a string, got 3"),
    ({"args": [{"when": "web", "arg": []}]}, r"args\[0\]\.arg: unknown key"),
    ({"args": [{"args": []}]}, r"args\[0\]\.when: missing"),
    ({"args": "--timing"}, r"args: expected an array"),
])
def test_a_bad_node_is_refused_naming_the_key(edits, named):
    with pytest.raises(ConfigError, match=named):
        parse_cell(small(**edits), "small", where="small.toml")


@pytest.mark.parametrize("edit, named", [
    (lambda d: d.update(nodes=d.pop("node")), r"small.toml: nodes: unknown key"),
    (lambda d: d.update(extra={}), r"small.toml: extra: unknown key"),
    (lambda d: d["cell"].update(abut="x"), r"cell\.abut: unknown key"),
    (lambda d: d.pop("params"), r"params: missing"),
    (lambda d: d["params"].update(client="x"), r"flags\.client: also a parameter"),
    (lambda d: d["flags"].update(twice=["{client}"]), r"unknown placeholder \{client\}"),
    (lambda d: d.update(node=[]), r"expected one \[\[node\]\] table or more"),
])
def test_a_bad_cell_is_refused_naming_the_key(edit, named):
    data = tomllib.loads(SMALL)
    edit(data)
    with pytest.raises(ConfigError, match=named):
        parse_cell(data, "small", where="small.toml")


def test_a_plan_names_the_value_the_command_did_not_give():
    cell = parse_cell(tomllib.loads(SMALL), "small")
    values = dict(VALUES)
    del values["timing"]
    with pytest.raises(ConfigError, match=r"no value for timing \(lockstep or realtime\)"):
        plan(cell, values)
    with pytest.raises(ConfigError, match=r"node robot: \{timing\} has no single value"):
        plan(cell, {**VALUES, "timing": None})


def test_an_unknown_cell_or_a_broken_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown cell 'simm' \(known: .*'sim'"):
        load_cell("simm")
    broken = tmp_path / "broken.toml"
    broken.write_text("[[node]\n")
    with pytest.raises(ConfigError, match="cell file .*broken.toml"):
        load_cell(broken)
    mine = tmp_path / "mine.toml"
    mine.write_text(SMALL)
    assert load_cell(mine).name == "mine"
    assert Path(CELL_DIR, "sim.toml").is_file()
