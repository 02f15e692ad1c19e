"""The command line's side of profiles: `--profile` and `--set KEY=VALUE`."""

from __future__ import annotations

from typing import Any

import tomllib

from shared.params.loader import ConfigError
from shared.params.profile import Profile, load_profile


def parse_override(text: str) -> tuple[str, Any]:
    """Parse a `key=value` command-line override; the value is read as TOML."""
    if "=" not in text:
        raise ConfigError(f"override {text!r}: expected key=value")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word is a string
    return key.strip(), value


def add_profile_arguments(parser, example: str = "controller.spring_main.k=30") -> None:
    """--profile and --set, as every service and tool takes them."""
    parser.add_argument("--profile", default="authoritative",
                        help="profile name (configs/profiles) or TOML path")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help=f"override a profile value, e.g. {example}")


def profile_from_args(args, who: str) -> Profile:
    """The profile the command line asks for; a bad one ends the program, naming the key."""
    try:
        return load_profile(args.profile, dict(parse_override(s) for s in args.set))
    except ConfigError as exc:
        raise SystemExit(f"{who}: {exc}") from None
