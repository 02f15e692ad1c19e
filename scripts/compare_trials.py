#!/usr/bin/env python3
"""Compare two benches trial by trial: the verdict and t_a of every trial, to the tick.

    scripts/compare_trials.py BEFORE/trials.json AFTER/trials.json [--fields e_d,e_theta]

A trial is named by its experiment, controller, profile, object, motion and seed. Prints
every trial whose success, failure or t_a (and any --fields) differ, the trials only one
file has, and a summary; exits 1 when anything differs, so a refactor can be held to "the
same handovers".
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

KEY = ("experiment", "controller", "profile", "object", "motion", "seed")
VERDICT = ("success", "failure", "t_a")


def load(path: Path) -> dict[tuple, dict]:
    """The trials of a trials.json (a list) or trials.jsonl (one record a line)."""
    text = path.read_text()
    records = json.loads(text) if path.suffix == ".json" else \
        [json.loads(line) for line in text.splitlines() if line.strip()]
    return {tuple(r.get(k) for k in KEY): r for r in records}


def differences(before: dict, after: dict, fields: tuple[str, ...]) -> list[str]:
    out = []
    for key in sorted(before.keys() | after.keys(), key=str):
        name = "/".join(str(k) for k in key)
        if key not in after or key not in before:
            out.append(f"{name}: only in {'before' if key in before else 'after'}")
            continue
        changed = [f"{f} {before[key].get(f)!r} -> {after[key].get(f)!r}" for f in fields
                   if before[key].get(f) != after[key].get(f)]
        if changed:
            out.append(f"{name}: " + ", ".join(changed))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("before", type=Path)
    p.add_argument("after", type=Path)
    p.add_argument("--fields", default="", help="more fields to compare, comma-separated")
    args = p.parse_args(argv)
    fields = VERDICT + tuple(f for f in args.fields.split(",") if f)
    before, after = load(args.before), load(args.after)
    diff = differences(before, after, fields)
    for line in diff:
        print(line)
    same = len(before.keys() & after.keys()) - sum(": only in" not in d for d in diff)
    print(f"{len(before)} trials before, {len(after)} after; {same} the same in "
          f"{', '.join(fields)}; {len(diff)} differ")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
