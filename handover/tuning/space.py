"""A study's search space: which profile values vary and over what, from a small TOML
file (`configs/tuning/<name>.toml`, or a path). Pure, but for reading the file and
checking each key against the profile it tunes."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from shared.params import ConfigError, load_profile, profile_data
from shared.params.loader import CONFIG_DIR, read_toml

SPACE_DIR = CONFIG_DIR / "tuning"
OBJECTIVES = ("t_a", "energy")


@dataclass(frozen=True)
class Param:
    """One varied value: `key` (a --set key), and a range [low, high] (on a log scale if
    `log`, on a grid of `step` if given, integers if `integer`) or a list of `choices`."""

    key: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    step: float | None = None
    integer: bool = False
    choices: tuple = ()

    def suggest(self, trial) -> Any:
        """The value an Optuna trial draws for this parameter."""
        if self.choices:
            return trial.suggest_categorical(self.key, list(self.choices))
        if self.integer:
            return trial.suggest_int(self.key, int(self.low), int(self.high), log=self.log,
                                     step=int(self.step or 1))
        return trial.suggest_float(self.key, self.low, self.high, log=self.log,
                                   step=self.step)

    def distribution(self):
        """Optuna's distribution of this parameter (to enqueue a fixed set)."""
        import optuna.distributions as d

        if self.choices:
            return d.CategoricalDistribution(list(self.choices))
        if self.integer:
            return d.IntDistribution(int(self.low), int(self.high), log=self.log,
                                     step=int(self.step or 1))
        return d.FloatDistribution(self.low, self.high, log=self.log, step=self.step)

    def contains(self, value: Any) -> bool:
        if self.choices:
            return value in self.choices
        return isinstance(value, int | float) and self.low <= value <= self.high


@dataclass(frozen=True)
class Space:
    """A profile, the objective of its study and the parameters it varies."""

    name: str
    profile: str
    objective: str
    params: tuple[Param, ...]

    def param(self, key: str) -> Param:
        return next(p for p in self.params if p.key == key)

    def profile_values(self) -> dict[str, Any]:
        """The profile's own value of each varied key (None where it has none)."""
        data = profile_data(self.profile)
        out = {}
        for p in self.params:
            node = data
            for part in p.key.split("."):
                node = node.get(part) if isinstance(node, dict) else None
            out[p.key] = node
        return out

    def grid(self) -> dict[str, list]:
        """Every parameter's choices (the grid sampler's space), or ConfigError."""
        ranged = [p.key for p in self.params if not p.choices]
        if ranged:
            raise ConfigError(f"the grid sampler needs choices for every parameter: "
                              f"{ranged[0]} has a range")
        return {p.key: list(p.choices) for p in self.params}


def _param(key: str, table: Any, where: str) -> Param:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: params.{key}: expected a table")
    unknown = sorted(set(table) - {"low", "high", "log", "step", "int", "choices"})
    if unknown:
        raise ConfigError(f"{where}: params.{key}.{unknown[0]}: unknown key")
    if "choices" in table:
        choices = table["choices"]
        if not isinstance(choices, list) or not choices or set(table) - {"choices"}:
            raise ConfigError(f"{where}: params.{key}: choices is a non-empty list, alone")
        return Param(key, choices=tuple(choices))
    try:
        low, high = float(table["low"]), float(table["high"])
    except KeyError as exc:
        raise ConfigError(f"{where}: params.{key}: {exc.args[0]} missing") from None
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: params.{key}: low and high are numbers") from None
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise ConfigError(f"{where}: params.{key}: expected low < high, got {low}, {high}")
    log = bool(table.get("log", False))
    if log and low <= 0:
        raise ConfigError(f"{where}: params.{key}: a log range needs low > 0")
    step = table.get("step")
    if step is not None and (log or not isinstance(step, int | float) or step <= 0):
        raise ConfigError(f"{where}: params.{key}: step is a positive number, not with log")
    return Param(key, low, high, log, None if step is None else float(step),
                 bool(table.get("int", False)))


def _space_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    return path if path.suffix == ".toml" or path.exists() else SPACE_DIR / f"{path}.toml"


def load_space(name_or_path: str | Path) -> Space:
    """The search space `configs/tuning/<name>.toml` or the TOML file at a path, each key
    checked: it must be a value of the profile, and every range's ends must load."""
    path = _space_path(name_or_path)
    if not path.is_file():
        known = sorted(p.stem for p in SPACE_DIR.glob("*.toml"))
        raise ConfigError(f"search space {str(name_or_path)!r} not found (known: {known})")
    data = read_toml(path, "search space")
    where = str(path)
    unknown = sorted(set(data) - {"profile", "objective", "params"})
    if unknown:
        raise ConfigError(f"{where}: {unknown[0]}: unknown key")
    profile = data.get("profile", "authoritative")
    objective = data.get("objective", "t_a")
    if objective not in OBJECTIVES:
        raise ConfigError(f"{where}: objective {objective!r}: one of {list(OBJECTIVES)}")
    tables = data.get("params")
    if not isinstance(tables, dict) or not tables:
        raise ConfigError(f"{where}: no [params.\"KEY\"] table")
    params = tuple(_param(k, v, where) for k, v in tables.items())
    for p in params:  # every end of every range is a valid profile
        for value in p.choices or (p.low, p.high):
            load_profile(profile, {p.key: int(value) if p.integer else value})
    return Space(path.stem, profile, objective, params)
