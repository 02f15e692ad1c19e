"""How a study judges one parameter set from its trials' records: the objective (SR
first, then the mean t_a or the peak energy near the hand) and the constraints, each
feasible at <= 0, as Optuna's constrained samplers read them. Pure: plain records in."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from shared.paper import paper_cell

# The safety bounds a tuned profile must keep in every trial (issue text, docs/safety.md).
STILL_HAND_SPEED_MAX = 0.25  # m/s, the TCP relative to a still hand within 20 cm
JOINT_SPEED_MAX = 0.80  # of each joint's speed limit
# SR first: one failed trial in a hundred costs more than any mean t_a or energy.
FAILURE_WEIGHT = 1000.0
CONSTRAINTS = ("reflexes", "contacts", "still_hand_speed", "joint_speed")


@dataclass(frozen=True)
class Evaluation:
    """One parameter set's figures over its trials. `value` is what the study minimises;
    `constraints` (each <= 0 when met) what it must keep."""

    n: int
    successes: int
    ta_ratio: float | None  # mean over the cells of (mean t_a / the paper's)
    ta_ratio_worst: float | None  # the worst cell's
    mean_t_a: float | None  # s, over the successful trials
    energy: float | None  # J, mean over the trials of the peak kinetic energy near the hand
    still_hand_speed: float  # m/s, the largest over the trials
    joint_speed: float  # the largest |dq| / limit over the trials
    reflexes: int
    contacts: int
    value: float
    constraints: tuple[float, ...]

    @property
    def sr(self) -> float:
        return 100.0 * self.successes / self.n if self.n else 0.0

    @property
    def feasible(self) -> bool:
        return self.successes == self.n and all(c <= 0 for c in self.constraints)

    def as_dict(self) -> dict:
        return asdict(self) | {"sr": self.sr, "feasible": self.feasible}


def _cell(r: dict) -> tuple[str, str, str]:
    return r["experiment"], r["object"], r["motion"]


def ta_ratios(records: list[dict]) -> dict[tuple, float]:
    """Per cell with a success: its mean t_a over the paper's."""
    by_cell: dict[tuple, list[float]] = {}
    for r in records:
        if r["success"] and r.get("t_a") is not None:
            by_cell.setdefault(_cell(r), []).append(r["t_a"])
    return {c: float(np.mean(v)) / paper_cell(*c)["t_a"][0] for c, v in by_cell.items()}


def _largest(records: list[dict], key: str) -> float:
    return max((r[key] for r in records if r.get(key) is not None), default=0.0)


def evaluate(records: list[dict], objective: str, planned: int | None = None) -> Evaluation:
    """The figures of one parameter set. Trials planned but not run (the set was stopped
    after a failure) count as failures: `planned` is how many the set would have run."""
    n = max(len(records), planned or 0)
    successes = sum(bool(r["success"]) for r in records)
    ratios = ta_ratios(records)
    times = [r["t_a"] for r in records if r["success"] and r.get("t_a") is not None]
    energies = [r["peak_kinetic_energy_near_hand"] for r in records
                if r.get("peak_kinetic_energy_near_hand") is not None]
    ev = {"ta_ratio": float(np.mean(list(ratios.values()))) if ratios else None,
          "energy": float(np.mean(energies)) if energies else None}
    still = _largest(records, "peak_rel_speed_near_still_hand")
    joint = _largest(records, "peak_dq_ratio")
    reflexes = sum(bool(r.get("reflex")) or r["failure"] == "reflex" for r in records)
    contacts = sum(r["failure"] == "contact" or r.get("min_hand_clearance") == 0.0
                   for r in records)
    # The objective's own figure: a set whose trials never finished scores as the worst.
    figure = ev["ta_ratio"] if objective == "t_a" else ev["energy"]
    value = FAILURE_WEIGHT * (n - successes) / max(n, 1) + (figure if figure is not None
                                                             else FAILURE_WEIGHT)
    return Evaluation(
        n=n, successes=successes, ta_ratio=ev["ta_ratio"],
        ta_ratio_worst=max(ratios.values()) if ratios else None,
        mean_t_a=float(np.mean(times)) if times else None, energy=ev["energy"],
        still_hand_speed=still, joint_speed=joint, reflexes=reflexes, contacts=contacts,
        value=value,
        constraints=(float(reflexes), float(contacts), still - STILL_HAND_SPEED_MAX,
                     joint - JOINT_SPEED_MAX))


def should_stop(records: list[dict]) -> bool:
    """A set is stopped (pruned) once a trial failed or broke a safety bound: it can no
    longer be a feasible SR-100 % set, and its other trials would cost time for nothing."""
    return any(not r["success"] or bool(r.get("reflex")) or r.get("min_hand_clearance") == 0.0
               or (r.get("peak_rel_speed_near_still_hand") or 0.0) > STILL_HAND_SPEED_MAX
               or (r.get("peak_dq_ratio") or 0.0) > JOINT_SPEED_MAX for r in records)
