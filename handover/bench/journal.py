"""The bench's files of trial records under --out: trials.jsonl, one record a line,
appended as each trial finishes so that a stopped run keeps every finished trial and
`--resume` runs only the trials it lacks; trials.json (every record, in plan order) and
meta.json (the run's settings), which `--rerender` reads back."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from handover.bench.plan import TrialSpec, record_key, trial_name
from shared.files import write_atomically

JOURNAL = "trials.jsonl"


class ResumeError(ValueError):
    """The trials already recorded under --out are not from this plan."""


def resume(specs: list[TrialSpec], done: list[dict], overrides: dict, seed_base: int,
           parameters: dict[str, dict]) -> tuple[list[dict], list[TrialSpec]]:
    """(the recorded trials to keep, the specs still to run). A trial that raised is run
    again. Raises ResumeError when a record was run with other overrides, another seed
    base or other profile parameters (`parameters`: each profile's, as the records hold
    them), or answers no spec of this plan: mixing them would make cells that no one run
    gives."""
    wanted = json.loads(json.dumps(overrides))  # as the records hold them after JSON
    profiles = json.loads(json.dumps(parameters))
    planned = {s.key for s in specs}
    kept: dict[tuple, dict] = {}
    for r in done:
        if r.get("overrides") != wanted or r.get("seed_base", 0) != seed_base:
            raise ResumeError(
                f"the recorded trials were run with --set {_sets(r.get('overrides'))} and "
                f"--seed-base {r.get('seed_base', 0)}; this run has --set {_sets(wanted)} "
                f"and --seed-base {seed_base}. Resume with the same, or use another --out")
        if r["profile"] in profiles and r.get("parameters") != profiles[r["profile"]]:
            raise ResumeError(
                f"the profile {r['profile']} has changed since {trial_name(r)} was run: "
                "resume with the profile it was run with, or use another --out")
        if record_key(r) not in planned:
            raise ResumeError(
                f"a recorded trial is not in this plan ({trial_name(r)}): resume with the same "
                "--runs, --profile, --controller and --seed-base, or use another --out")
        kept[record_key(r)] = r  # the last record of a trial wins
    kept = {k: r for k, r in kept.items() if r["failure"] != "error"}
    return list(kept.values()), [s for s in specs if s.key not in kept]


def _sets(overrides: dict | None) -> str:
    return " ".join(f"{k}={v}" for k, v in (overrides or {}).items()) or "(none)"


def read_journal(path: Path) -> list[dict]:
    """The records in trials.jsonl; a last line cut short (the run was killed while
    writing it) is left out."""
    lines = path.read_text().splitlines()
    records = []
    for i, line in enumerate(lines):
        try:
            records.append(json.loads(line))
        except ValueError:
            if i < len(lines) - 1:
                raise ResumeError(f"{path}: line {i + 1} is not a trial record") from None
    return records


def rewrite_journal(path: Path, records: list[dict]) -> None:
    """trials.jsonl holding `records` only: a line cut short by the stop, or a trial that
    raised and runs again, is not left in it (appending after a cut line would join the
    two into one bad line). Written aside and renamed, so a stop here loses nothing."""
    write_atomically(path, "".join(json.dumps(r) + "\n" for r in records))


@contextmanager
def appending(path: Path, resume: bool, parameters: dict[str, dict],
              seed_base: int) -> Iterator[Callable[[dict], None]]:
    """A function that appends a finished trial's record to trials.jsonl at `path` (a new
    file unless `resume`), with its profile's parameters and the seed base."""
    with path.open("a" if resume else "w") as f:
        def append(record: dict) -> None:
            record["parameters"] = parameters[record["profile"]]
            record["seed_base"] = seed_base
            f.write(json.dumps(record) + "\n")
            f.flush()  # a run stopped at any point keeps every finished trial

        yield append


def write_records(out: Path, records: list[dict], meta: dict) -> None:
    """trials.json (every record, in plan order) and meta.json under `out`."""
    write_atomically(out / "trials.json", json.dumps(records, indent=1))
    write_atomically(out / "meta.json", json.dumps(meta, indent=1))


def read_records(out: Path) -> tuple[list[dict], dict]:
    """(the records in trials.json, meta.json) under `out`."""
    records = json.loads((out / "trials.json").read_text())
    meta = json.loads((out / "meta.json").read_text())
    return records, meta
