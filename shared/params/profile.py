"""Profiles: a named set of controller, gripper module and baseline parameters, from
`configs/profiles/<name>.toml` (with `extends`) and dotted overrides."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from shared.params.controller import ControllerParams
from shared.params.gripper import GripperModuleParams
from shared.params.loader import CONFIG_DIR, ConfigError, build, read_toml
from shared.params.replan import ReplanParams

PROFILE_DIR = CONFIG_DIR / "profiles"


@dataclass(frozen=True)
class Profile:
    """A named robot behaviour profile (authoritative, cooperative, or a user's own).
    `replan` parameterises the re-planning baseline, which the bench runs beside VMC."""

    name: str
    controller: ControllerParams
    gripper: GripperModuleParams = field(default_factory=GripperModuleParams)
    replan: ReplanParams = field(default_factory=ReplanParams)
    description: str = ""


def _merge(base: dict, override: dict) -> dict:
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _profile_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    return PROFILE_DIR / f"{name_or_path}.toml"


def _profile_data(name_or_path: str | Path, seen: tuple[str, ...] = ()) -> dict:
    path = _profile_path(name_or_path)
    if not path.is_file():
        known = sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))
        raise ConfigError(f"profile {str(name_or_path)!r} not found (known: {known})")
    if str(path) in seen:
        raise ConfigError(f"profile {path}: circular 'extends'")
    data = read_toml(path, "profile")
    name = data.get("name", path.stem)
    parent = data.pop("extends", None)
    provenance = data.pop("provenance", {})
    if not isinstance(provenance, dict):
        raise ConfigError(f"{path}: provenance must be a table")
    if parent is not None:
        if not isinstance(parent, str):
            raise ConfigError(f"{path}: extends must be a profile name")
        # A profile beside it, else a shipped one (a tuned profile kept with its study).
        parent_path = path.parent / f"{parent}.toml"
        if not parent_path.is_file():
            parent_path = PROFILE_DIR / f"{parent}.toml"
        data = _merge(_profile_data(parent_path, seen + (str(path),)), data)
    data["name"] = name
    return data


def profile_provenance(name_or_path: str | Path) -> dict:
    """The profile file's own [provenance] table (where a tuned profile came from: its
    study, seeds, date, commit), {} when it has none."""
    provenance = read_toml(_profile_path(name_or_path), "profile").get("provenance", {})
    if not isinstance(provenance, dict):
        raise ConfigError(f"{name_or_path}: provenance must be a table")
    return provenance


def apply_overrides(data: dict, overrides: dict[str, Any]) -> dict:
    """Set dotted keys (`controller.spring_main.k`) in nested TOML data, returning a copy."""
    out = _merge(data, {})
    for dotted, value in overrides.items():
        node = out
        parts = dotted.split(".")
        for part in parts[:-1]:
            child = node.get(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"{dotted}: {part} is not a table")
            node[part] = dict(child)
            node = node[part]
        node[parts[-1]] = value
    return out


def load_profile(name_or_path: str | Path = "authoritative",
                 overrides: dict[str, Any] | None = None) -> Profile:
    """Load a profile by name (configs/profiles/<name>.toml) or path, with dotted overrides."""
    data = _profile_data(name_or_path)
    if overrides:
        data = apply_overrides(data, overrides)
    return build(Profile, data)


def profile_data(name_or_path: str | Path) -> dict:
    """The profile's plain TOML data, its `extends` merged in, before any override."""
    return _profile_data(name_or_path)
