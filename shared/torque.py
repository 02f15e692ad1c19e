"""The torque limiter every torque leaves through: the controller stack's exit, and the
Franka driver's before franky (services.controller.core, services.franka.service).

The law is compiled (numba, cached beside this file) so that it costs little in a 1 kHz
loop; `TorqueLimiter` keeps the previous torque between calls.
"""

from __future__ import annotations

import math

import numpy as np

from shared.jit import kernel
from shared.robot import PANDA_LIMITS, FrankaLimits


@kernel()
def limit_torque(previous, request, tau_max, max_step, out):
    """The torque limiter's law: out = request clipped to +-tau_max and to within
    max_step of previous; a non-finite request keeps previous. Returns 0 (unchanged),
    1 (clipped) or 2 (non-finite request refused)."""
    n = request.shape[0]
    finite = True
    for j in range(n):
        if not math.isfinite(request[j]):
            finite = False
    if not finite:
        for j in range(n):
            out[j] = previous[j]
        return 2
    changed = 0
    for j in range(n):
        lo = max(previous[j] - max_step, -tau_max[j])
        hi = min(previous[j] + max_step, tau_max[j])
        v = min(max(request[j], lo), hi)
        if v != request[j]:
            changed = 1
        out[j] = v
    return changed


class TorqueLimiter:
    """The one exit for torques: clip to the Franka torque limits and rate limit.

    The rate limit (1000 Nm/s, so 1 Nm per 1 ms tick) applies between consecutive
    commands; `reset(tau)` seeds the previous command (the torque the robot already
    holds, e.g. gravity at start-up) so the first command does not jump. Non-finite
    requests are replaced by the previous command and reported. Constructing one loads
    the compiled law.
    """

    def __init__(self, limits: FrankaLimits = PANDA_LIMITS) -> None:
        self.tau_max = np.array(limits.tau_max, dtype=float)
        self.max_step = limits.dtau_max * limits.tick_s
        self.previous: np.ndarray | None = None
        self.refused = False  # the last request was not finite: the previous torque went
        # Load (or compile) the law now: its first call costs tens of milliseconds, which
        # must not land in a robot's first torque after start.
        limit_torque(np.zeros_like(self.tau_max), np.zeros_like(self.tau_max), self.tau_max,
                     self.max_step, np.empty_like(self.tau_max))

    def reset(self, tau: np.ndarray) -> None:
        self.previous = np.clip(np.asarray(tau, dtype=float), -self.tau_max, self.tau_max)

    def limit(self, request: np.ndarray) -> tuple[np.ndarray, bool]:
        """(torque to send, whether the request was changed)."""
        if self.previous is None:
            self.reset(np.zeros_like(self.tau_max))
        tau = np.empty_like(self.tau_max)
        changed = limit_torque(self.previous, np.asarray(request, dtype=float),
                               self.tau_max, self.max_step, tau)
        self.previous = tau
        self.refused = changed == 2
        return tau.copy(), changed != 0
