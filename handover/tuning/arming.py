"""Will a parameter set's controller start at all? The stack refuses a first target that
stores more virtual energy than `max_initial_energy`, and a refused Experiment II trial
waits for a target it never takes: a timeout. The stored energy grows with the springs,
so a set with stronger springs refuses more of Experiment II's random start poses, most
of which a study's few training seeds never draw (docs/tuning.md has the figures).

The check is cheap: the controller's inputs at its first tracked target are the same
for every set (before it the arm only holds itself), so they are made once per study,
for many training seeds, and each set's stack is then judged on them, one tick each.
"""

from __future__ import annotations

from dataclasses import dataclass

from handover.bench.plan import EXP2_MOTION, EXP2_OBJECT, exp2_start_pose
from handover.episode import FirstTarget, first_target
from services.controller.stack import ControlStack
from shared.params import load_profile


def experiment_two_first_target(job: tuple[str, int]) -> tuple[int, FirstTarget]:
    """(seed, the controller's inputs at its first target in Experiment II's trial) for
    a job (profile, seed)."""
    profile, seed = job
    return seed, first_target(EXP2_OBJECT, EXP2_MOTION, seed, start_q=exp2_start_pose(seed),
                              profile_name=profile)


def arming_energy(controller_params, inputs: FirstTarget) -> float:
    """The virtual energy (J) a fresh stack with these parameters judges on the first
    target."""
    stack = ControlStack(controller_params)
    stack.tick(inputs.state, inputs.target, inputs.alpha)
    return float(stack.arming_energy)


@dataclass(frozen=True)
class ArmingCheck:
    """The first targets of Experiment II trials at `seeds` (training seeds), and the
    refusals of the profile's own values there: a set may refuse no more of them."""

    profile: str
    seeds: tuple[int, ...]
    inputs: tuple[FirstTarget, ...]
    baseline: tuple[int, ...]  # the seeds the profile's own values are refused at

    @classmethod
    def make(cls, profile: str, seeds, pool) -> ArmingCheck:
        """The inputs for `seeds`, made on `pool` (handover.pool)."""
        seeds = tuple(seeds)
        made = dict(pool.run(experiment_two_first_target, [(profile, s) for s in seeds]))
        inputs = tuple(made[s] for s in seeds)
        check = cls(profile, seeds, inputs, ())
        return cls(profile, seeds, inputs, check.refused({}))

    def energies(self, overrides: dict) -> list[float]:
        return self._energies(load_profile(self.profile, overrides).controller)

    def _energies(self, params) -> list[float]:
        return [arming_energy(params, i) for i in self.inputs]

    def refused(self, overrides: dict) -> tuple[int, ...]:
        """The seeds whose first target the set's controller refuses."""
        params = load_profile(self.profile, overrides).controller
        return tuple(s for s, e in zip(self.seeds, self._energies(params))
                     if e > params.max_initial_energy)
