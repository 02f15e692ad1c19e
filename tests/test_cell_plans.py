"""The cell files start the same processes, with the same arguments, as the five graphs
built by hand before them: `handover run` (sim, robot, laptop), `handover demo`,
`handover reach` and the two benchmark scripts, over their main flag combinations.

tests/cell_plans.json holds what the hand-built graphs gave for fixed inputs (fixed
ports, prefixes and folders). A flag changed on purpose: rerun with
UPDATE_CELL_PLANS=1 to write the new plans there, and read the diff.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import pytest

from handover import demo, reach, run
from handover.cell import Launch
from scripts import bench_headset, bench_realtime
from shared.params import CONFIG_DIR
from shared.robot import robot_model

FIXTURE = Path(__file__).with_name("cell_plans.json")
CASES = json.loads(FIXTURE.read_text())
UPDATE = os.environ.get("UPDATE_CELL_PLANS") == "1"


def _run(i: dict) -> tuple[Launch, ...]:
    return run.plan_for(run.parse_args(i["argv"]))


def _demo(i: dict) -> tuple[Launch, ...]:
    replay = Path(i["replay"]) if i["replay"] else None
    out = Path(i["out"])
    logs = out / (f"{i['obj']}-{i['motion']}-{i['seed']}" if replay is None
                  else f"replay-{replay.stem}")
    return demo.handover_plan(i["obj"], i["motion"], i["seed"], i["profile"], logs,
                              endpoint=i["endpoint"], udp=i["udp"], prefix=i["prefix"],
                              timing=i["timing"], record=i["record"], capture=i["capture"],
                              replay=replay, controller=i["controller"], robot=i["robot"],
                              reflexes=i["reflexes"], wall_origin=i.get("wall_origin"))


def _reach(i: dict) -> tuple[Launch, ...]:
    p = argparse.ArgumentParser()
    reach.add_arguments(p)
    args = reach.with_defaults(p.parse_args(i["argv"]))
    fci = i["fci_host"]
    model = robot_model("fr3" if fci else args.model).name
    return reach.reach_plan(args, model, i["endpoint"], i["prefix"], fci,
                            Path(i["driver_stats"]) if fci else None)


def _bench_realtime(i: dict) -> tuple[Launch, ...]:
    return bench_realtime.loop_plan(i["mode"], i["profile"], Path(i["out"]), i["wait"],
                                    i["rt_priority"], i["recorder"], i["endpoint"],
                                    i["prefix"])


def _bench_headset(i: dict) -> tuple[Launch, ...]:
    return bench_headset.bridge_plan(i["endpoint"], i["prefix"], i["udp"], i["web"],
                                     i["hts_udp"], i["hts_tcp"], Path(i["tmp"]))


PLANS = {"run": _run, "demo": _demo, "reach": _reach, "bench_realtime": _bench_realtime,
         "bench_headset": _bench_headset}


@pytest.fixture
def secure_cell_here(tmp_path, monkeypatch):
    """A folder `cell` with every file `handover certs` makes, as the cases name it."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cell").mkdir()
    for name in set(run.SECURE_FILES["robot"]) | set(run.SECURE_FILES["laptop"]):
        (tmp_path / "cell" / name).write_text("x")


def _as_lists(launches: tuple[Launch, ...]) -> list[list]:
    configs = str(CONFIG_DIR)
    return [[n.name, n.module, [a.replace(configs, "{configs}") for a in n.argv], n.grace_s]
            for n in launches]


@pytest.mark.parametrize("case", CASES["cases"], ids=lambda c: c["case"])
def test_a_cell_file_starts_what_the_hand_built_graph_started(case, secure_cell_here):
    got = _as_lists(PLANS[case["command"]](case["inputs"]))
    if UPDATE:
        case["launches"] = got
        return
    assert got == case["launches"]


def test_every_command_and_main_combination_is_covered():
    commands = {c["command"] for c in CASES["cases"]}
    assert commands == set(PLANS)
    names = [c["case"] for c in CASES["cases"]]
    assert len(names) == len(set(names))


def teardown_module() -> None:
    if UPDATE:
        FIXTURE.write_text(dump(CASES))


def dump(data: dict) -> str:
    """The fixture, one process a line."""
    out = ['{"about": ' + json.dumps(data["about"]) + ', "cases": [']
    for i, c in enumerate(data["cases"]):
        out.append(' {"case": ' + json.dumps(c["case"]) + ', "command": '
                   + json.dumps(c["command"]) + ",")
        out.append('  "inputs": ' + json.dumps(c["inputs"]) + ",")
        out.append('  "launches": [')
        out += ["   " + json.dumps(n) + ("," if j < len(c["launches"]) - 1 else "")
                for j, n in enumerate(c["launches"])]
        out.append("  ]}" + ("," if i < len(data["cases"]) - 1 else ""))
    return "\n".join(out + ["]}"]) + "\n"
