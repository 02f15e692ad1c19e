"""The bench's trials: which run (Experiments I and II, profiles, controllers, seeds), in
what order the pool starts them, and the keys of a trial's record.

Experiment I: four objects x {rotation, translation}, one motion right after the robot
starts, the same start pose. Experiment II: the box from random start poses (even seeds
below the hand), the object moved after the gripper module activates. Every cell runs the
same seeds. Another object set (`object_set`: the wide set, every catalog object) runs
Experiment I over its objects, without Experiment II. Pure, but for Experiment II's start
pose (drawn in the box's MuJoCo scene).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

from handover.episode import CONTROLLERS
from handover.startpose import sample_start_pose, scene_collision_test
from services.simbot.person import PALM_START, BringParams, SimulatedPerson
from shared.catalog import load_catalog, lookup
from shared.paper import EXP1_MOTIONS, PAPER_OBJECTS
from shared.params import ConfigError, SimbotParams

PROFILES = ("authoritative", "cooperative")
RUNS = 20
QUICK_RUNS = 2
EXP2_OBJECT, EXP2_MOTION = "cardboard_box", "after_activation"
# The trials whose trace the Fig. 5-like plot shows: (a) a cup translation, (b) a start
# below the hand in Experiment II (even seeds), both VMC authoritative, the first seed.
FIG5_TRIALS = (("I", "plastic_cup", "translation"), ("II", EXP2_OBJECT, EXP2_MOTION))
SPEC_KEYS = ("experiment", "controller", "profile", "object", "motion", "seed")
FAILURES = ("contact", "drop", "timeout", "reflex", "error")
# handover.episode's safety figures, one record key each (m, m/s, J; reflex: its reason).
PEAKS = ("peak_dq_ratio", "peak_tcp_speed", "peak_rel_speed_near_hand",
         "peak_rel_speed_near_still_hand", "peak_tcp_speed_near_hand",
         "peak_kinetic_energy_near_hand")
SAFETY_KEYS = (*PEAKS, "min_hand_clearance", "reflex")


@dataclass(frozen=True)
class TrialSpec:
    experiment: str  # "I" or "II"
    controller: str  # "vmc" or "replan"
    profile: str
    object: str
    motion: str
    seed: int
    trace: bool = False  # record the Fig. 5 trace

    @property
    def key(self) -> tuple:
        return tuple(getattr(self, k) for k in SPEC_KEYS)


def record_key(record: dict) -> tuple:
    """The spec a trial record answers, as TrialSpec.key."""
    return tuple(record[k] for k in SPEC_KEYS)


def trial_name(r: dict) -> str:
    """A trial record in words, for messages and the report."""
    return (f"Exp {r['experiment']} {r['object']} {r['motion']} seed {r['seed']}, "
            f"{r['controller']} {r['profile']}")


def plan_trials(runs: int = RUNS, profiles: tuple[str, ...] = PROFILES,
                controllers: tuple[str, ...] = CONTROLLERS,
                seed_base: int = 0, objects: str = "paper") -> list[TrialSpec]:
    """Every trial of Experiments I and II (or, for another object set, of Experiment I
    over it), seeds seed_base .. seed_base+runs-1 in every cell; the first seed of the
    Fig. 5 cells, VMC authoritative, records its trace."""
    cells = _cells() if objects == "paper" else \
        [("I", obj, motion) for obj in object_set(objects) for motion in EXP1_MOTIONS]
    specs = []
    for controller in controllers:
        for profile in profiles:
            for seed in range(seed_base, seed_base + runs):
                for experiment, obj, motion in cells:
                    trace = (controller == "vmc" and profile == "authoritative"
                             and seed == seed_base
                             and (experiment, obj, motion) in FIG5_TRIALS)
                    specs.append(TrialSpec(experiment, controller, profile, obj, motion,
                                           seed, trace))
    return specs


def _cells() -> list[tuple[str, str, str]]:
    return [("II", EXP2_OBJECT, EXP2_MOTION)] + [
        ("I", obj, motion) for obj in PAPER_OBJECTS for motion in EXP1_MOTIONS]


def object_set(name: str) -> tuple[str, ...]:
    """The objects of a set: "paper" (the paper's four), "wide" (every catalog object),
    or catalog names joined by commas; a ConfigError names an unknown one."""
    if name == "paper":
        return tuple(PAPER_OBJECTS)
    catalog = load_catalog()
    if name == "wide":
        return tuple(catalog)
    names = tuple(n.strip() for n in name.split(",") if n.strip())
    unknown = [n for n in names if n not in catalog]
    if unknown or not names:
        raise ConfigError(f"objects {name!r}: {unknown or 'none'} not in the catalog "
                          f"(known: paper, wide, or names from {sorted(catalog)})")
    return names


def bring_for(profile_name: str) -> BringParams | None:
    """The simulated person of a profile: cooperative profiles get one who brings the
    object toward the gripper."""
    return BringParams() if "cooperative" in profile_name else None


@functools.cache
def exp2_start_pose(seed: int) -> tuple[float, ...]:
    """Experiment II's start pose for `seed`, collision-checked in the box's scene."""
    person = SimulatedPerson.build(SimbotParams(), EXP2_OBJECT, "still", seed)
    robot = person.robot
    collides = scene_collision_test(robot.model, robot.ids.robot_bodies, robot.ids.arm_qpos)
    grasp = PALM_START @ lookup(EXP2_OBJECT).grasp_in_palm()
    return tuple(float(v) for v in sample_start_pose(seed, PALM_START, grasp, collides))


def longest_first(spec: TrialSpec) -> tuple[bool, bool, bool]:
    """Sort key that starts the trials expected to take longest first, so that the pool
    does not end with one worker busy on a long trial and the other idle: a VMC tick costs
    more CPU than the baseline's; a cooperative person's trials last longer and time out
    (13 s) most often; Experiment II's last longer than Experiment I's."""
    return (spec.controller != "vmc", bring_for(spec.profile) is None,
            spec.experiment != "II")


def in_plan_order(specs: list[TrialSpec], records: list[dict]) -> list[dict]:
    order = {s.key: i for i, s in enumerate(specs)}
    return sorted(records, key=lambda r: order[record_key(r)])
