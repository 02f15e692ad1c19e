"""A cell file: the nodes of a cell, their arguments and the machine each runs on.

One TOML file per deployment under `configs/cells/` (the format: docs/deployment.md,
"Cell files"). `load_cell` reads and checks one into frozen dataclasses; `plan` turns it,
with the values a command line chose (timing, profile, robot model, ...), into the
processes to start, in the order listed: the robot first (stopped first, on its brakes),
the recorder last (stopped last, it sees every message). Pure: no processes, no Zenoh.

    [params]                  # what the command fills in, with what it means
    profile = "the controller profile"
    [flags]                   # named argument lists, spliced into nodes' args
    client = ["--mode", "client", "--connect", "{endpoint}"]
    [[node]]
    name = "gripper"
    module = "services.gripper.service"
    machine = "robot"         # robot | laptop
    when = "record"           # optional: started only if every condition holds
    grace_s = 5.0             # optional: how long it may take to stop (s)
    args = ["{client}", "--profile", "{profile}",
            { when = "timing=lockstep", args = ["--wait", "sleep"] }]

An argument `"{name}"` standing alone is replaced by the value (a list is spliced in); a
placeholder inside a longer string takes a single value (`"127.0.0.1:{port}"`). A
condition is `name` (the value is set: true, a non-empty string or list), `!name` (it is
not) or `name=text` (the value is that text); a list of conditions holds if each does.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from shared.params import CONFIG_DIR, ConfigError, read_toml

CELL_DIR = CONFIG_DIR / "cells"
MACHINES = ("robot", "laptop")
DEFAULT_GRACE_S = 5.0

_NAME = re.compile(r"[a-z][a-z0-9_-]*\Z")
_PARAM = re.compile(r"[a-z][a-z0-9_]*\Z")
_MODULE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*\Z")
_PLACEHOLDER = re.compile(r"\{([^{}]*)\}")
_CONDITION = re.compile(r"(!?)([a-z][a-z0-9_]*)(?:=(.*))?\Z", re.S)


@dataclass(frozen=True)
class Condition:
    """`name` (set), `!name` (not set) or `name=text` (equal to text)."""

    param: str
    negated: bool = False
    equals: str | None = None

    def holds(self, values: Mapping[str, Any]) -> bool:
        value = values[self.param]
        if self.equals is not None:
            return str(value) == self.equals
        return bool(value) != self.negated


@dataclass(frozen=True)
class Group:
    """Arguments given only when every condition holds."""

    when: tuple[Condition, ...]
    args: tuple[str, ...]


@dataclass(frozen=True)
class Node:
    """One process of the cell: `python -m module args...` on `machine`."""

    name: str
    module: str
    machine: str
    args: tuple[str | Group, ...]
    when: tuple[Condition, ...] = ()
    grace_s: float = DEFAULT_GRACE_S


@dataclass(frozen=True)
class Cell:
    name: str
    about: str
    params: Mapping[str, str]  # name -> what it means
    flags: Mapping[str, tuple[str | Group, ...]]
    nodes: tuple[Node, ...]


@dataclass(frozen=True)
class Launch:
    """A process to start: what handover.procs.ServiceGroup.start takes."""

    name: str
    module: str
    argv: tuple[str, ...]
    machine: str
    grace_s: float


def cell_path(name_or_path: str | Path) -> Path:
    """configs/cells/<name>.toml, or the file given."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    return CELL_DIR / f"{name_or_path}.toml"


def known_cells() -> list[str]:
    return sorted(p.stem for p in CELL_DIR.glob("*.toml"))


def load_cell(name_or_path: str | Path) -> Cell:
    """The cell file (a name under configs/cells/ or a path), checked: an unknown key, a
    missing field, an unknown machine, placeholder or condition raises ConfigError
    naming it."""
    path = cell_path(name_or_path)
    if not path.is_file() and path.parent == CELL_DIR:
        raise ConfigError(f"unknown cell {str(name_or_path)!r} (known: {known_cells()})")
    return parse_cell(read_toml(path, "cell file"), path.stem, where=path.name)


def parse_cell(data: dict, name: str, where: str = "") -> Cell:
    """A cell from its file's data (`where` names the file in errors)."""
    at = f"{where}: " if where else ""
    _keys(data, {"cell", "params", "flags", "node"}, {"cell", "params", "node"}, at)
    head = _table(data["cell"], f"{at}cell")
    _keys(head, {"about"}, {"about"}, f"{at}cell.")
    about = _string(head["about"], f"{at}cell.about")
    params = _table(data["params"], f"{at}params")
    for key, doc in params.items():
        if not _PARAM.match(key):
            raise ConfigError(f"{at}params.{key}: a parameter's name is lower_case")
        _string(doc, f"{at}params.{key}")
    flags_data = _table(data.get("flags", {}), f"{at}flags")
    clash = sorted(set(flags_data) & set(params))
    if clash:
        raise ConfigError(f"{at}flags.{clash[0]}: also a parameter")
    flags = {key: _arguments(value, f"{at}flags.{key}", params, {})
             for key, value in flags_data.items()}
    nodes_data = data["node"]
    if not isinstance(nodes_data, list) or not nodes_data:
        raise ConfigError(f"{at}node: expected one [[node]] table or more")
    nodes = tuple(_node(raw, f"{at}node[{i}]", params, flags)
                  for i, raw in enumerate(nodes_data))
    return Cell(name, about, MappingProxyType(dict(params)), MappingProxyType(flags), nodes)


def plan(cell: Cell, values: Mapping[str, Any], machine: str | None = None
         ) -> tuple[Launch, ...]:
    """The processes of `cell` (those of `machine` only, if given) for the command's
    `values`, one for each of the cell's params; in the file's order."""
    missing = [p for p in cell.params if p not in values]
    if missing:
        raise ConfigError(f"cell {cell.name}: no value for {missing[0]} "
                          f"({cell.params[missing[0]]})")
    if machine is not None and machine not in MACHINES:
        raise ConfigError(f"cell {cell.name}: unknown machine {machine!r} (known: "
                          f"{list(MACHINES)})")
    out: list[Launch] = []
    for node in cell.nodes:
        if machine is not None and node.machine != machine:
            continue
        if not all(c.holds(values) for c in node.when):
            continue
        where = f"cell {cell.name}: node {node.name}"
        argv = _expand(node.args, values, cell.flags, where)
        out.append(Launch(node.name, node.module, tuple(argv), node.machine, node.grace_s))
    names = [n.name for n in out]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(f"cell {cell.name}: two nodes named {twice[0]!r} would start")
    return tuple(out)


def _node(raw: Any, where: str, params: Mapping[str, str],
          flags: Mapping[str, tuple]) -> Node:
    raw = _table(raw, where)
    if isinstance(raw.get("name"), str):
        where = f"{where} ({raw['name']})"
    _keys(raw, {"name", "module", "machine", "args", "when", "grace_s"},
          {"name", "module", "machine"}, f"{where}.")
    name = _string(raw["name"], f"{where}.name")
    if not _NAME.match(name):
        raise ConfigError(f"{where}.name = {name!r}: lower case, digits, '-' and '_'")
    module = _string(raw["module"], f"{where}.module")
    if not _MODULE.match(module):
        raise ConfigError(f"{where}.module = {module!r}: a dotted module name")
    machine = _string(raw["machine"], f"{where}.machine")
    if machine not in MACHINES:
        raise ConfigError(f"{where}.machine = {machine!r}: unknown machine (known: "
                          f"{list(MACHINES)})")
    grace = raw.get("grace_s", DEFAULT_GRACE_S)
    if isinstance(grace, bool) or not isinstance(grace, int | float) or not grace > 0:
        raise ConfigError(f"{where}.grace_s = {grace!r}: a number of seconds > 0")
    return Node(name, module, machine, _arguments(raw.get("args", []), f"{where}.args",
                                                  params, flags),
                _conditions(raw.get("when", ()), f"{where}.when", params), float(grace))


def _arguments(raw: Any, where: str, params: Mapping[str, str],
               flags: Mapping[str, tuple]) -> tuple[str | Group, ...]:
    if not isinstance(raw, list):
        raise ConfigError(f"{where}: expected an array, got {raw!r}")
    out: list[str | Group] = []
    for i, item in enumerate(raw):
        at = f"{where}[{i}]"
        if isinstance(item, dict):
            _keys(item, {"when", "args"}, {"when", "args"}, f"{at}.")
            when = _conditions(item["when"], f"{at}.when", params)
            if not isinstance(item["args"], list):
                raise ConfigError(f"{at}.args: expected an array, got {item['args']!r}")
            args = tuple(_argument(a, f"{at}.args[{j}]", params, flags)
                         for j, a in enumerate(item["args"]))
            out.append(Group(when, args))
        else:
            out.append(_argument(item, at, params, flags))
    return tuple(out)


def _argument(raw: Any, where: str, params: Mapping[str, str],
              flags: Mapping[str, tuple]) -> str:
    text = _string(raw, where)
    for name in _PLACEHOLDER.findall(text):
        if name in flags:
            if text != f"{{{name}}}":
                raise ConfigError(f"{where} = {text!r}: the flags {{{name}}} stand alone")
        elif name not in params:
            known = sorted(set(params) | set(flags))
            raise ConfigError(f"{where} = {text!r}: unknown placeholder {{{name}}} "
                              f"(known: {known})")
    if "{" in _PLACEHOLDER.sub("", text) or "}" in _PLACEHOLDER.sub("", text):
        raise ConfigError(f"{where} = {text!r}: an unmatched brace")
    return text


def _conditions(raw: Any, where: str, params: Mapping[str, str]) -> tuple[Condition, ...]:
    items = [raw] if isinstance(raw, str) else raw
    if not isinstance(items, list | tuple):
        raise ConfigError(f"{where}: expected a condition or an array of them, got {raw!r}")
    out = []
    for i, item in enumerate(items):
        at = where if isinstance(raw, str) else f"{where}[{i}]"
        match = _CONDITION.match(_string(item, at))
        if not match:
            raise ConfigError(f"{at} = {item!r}: a condition is name, !name or name=text")
        negated, param, equals = match.group(1) == "!", match.group(2), match.group(3)
        if param not in params:
            raise ConfigError(f"{at} = {item!r}: unknown parameter {param!r} (known: "
                              f"{sorted(params)})")
        if negated and equals is not None:
            raise ConfigError(f"{at} = {item!r}: !name or name=text, not both")
        out.append(Condition(param, negated, equals))
    return tuple(out)


def _expand(args: tuple[str | Group, ...], values: Mapping[str, Any],
            flags: Mapping[str, tuple], where: str) -> list[str]:
    out: list[str] = []
    for arg in args:
        if isinstance(arg, Group):
            if all(c.holds(values) for c in arg.when):
                out += _expand(arg.args, values, flags, where)
            continue
        whole = _PLACEHOLDER.fullmatch(arg)
        if whole and whole.group(1) in flags:
            out += _expand(flags[whole.group(1)], values, flags, where)
        elif whole:
            value = values[whole.group(1)]
            out += [_text(v, arg, where) for v in value] if isinstance(value, list | tuple) \
                else [_text(value, arg, where)]
        else:
            out.append(_PLACEHOLDER.sub(
                lambda found, arg=arg: _text(values[found.group(1)], arg, where), arg))
    return out


def _text(value: Any, arg: str, where: str) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, int | float | Path) and not isinstance(value, bool):
        return str(value)
    raise ConfigError(f"{where}: {arg} has no single value ({value!r})")


def _keys(data: dict, known: set[str], required: set[str], where: str) -> None:
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{where}{unknown[0]}: unknown key (known: {sorted(known)})")
    missing = sorted(required - set(data))
    if missing:
        raise ConfigError(f"{where}{missing[0]}: missing")


def _table(value: Any, where: str) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: expected a table, got {value!r}")
    return value


def _string(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    return value
