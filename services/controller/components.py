"""The virtual components of the VMC interaction layer (Section III-A), one implementation.

Each component's law is a small compiled function (numba) of one displacement or one
joint; the 1 kHz tick (services.controller.kernel) calls these same functions inside its
compiled loop, and the classes below apply them to rows of displacements for tools and
tests. Every class has the same interface, as in VMRobotControl.jl: `force(p, pdot)` (or
`torque(q, dq)` for joint-space components) and the stored `energy(p)`; adding a
component is adding a law and a class.

Sign convention: for the attractive pair components P = target - gripper and the force
acts on the gripper point (it pulls toward the target); for the repulsor P = point -
centre and the force pushes the point away.
"""

from __future__ import annotations

import math

import numpy as np

from shared.jit import kernel
from shared.params import (
    DamperParams,
    JointDampingParams,
    JointLimitParams,
    RepulsorParams,
    SaturatedSpringParams,
)

EPS = 1e-12
_LOG2 = math.log(2.0)


# --- the laws, on scalars (compiled; called from the tick kernel and from the classes) --


@kernel()
def spring_scale(k: float, fmax: float, r: float) -> float:
    """Eq. (1) as |F| / |p| at distance r: F = Fmax tanh(k r / Fmax) p / r. Fmax = 0 is
    a spring switched off (the cooperative profile's second spring)."""
    if fmax == 0.0:
        return 0.0
    return fmax * math.tanh(k * r / fmax) / max(r, EPS)


@kernel()
def spring_energy(k: float, fmax: float, r: float) -> float:
    """(Fmax^2 / k) log cosh(k r / Fmax) (J), whose gradient is eq. (1)'s force; log cosh
    written so that it cannot overflow."""
    if fmax == 0.0:
        return 0.0
    x = abs(k * r / fmax)
    return (fmax * fmax / k) * (x + math.log1p(math.exp(-2.0 * x)) - _LOG2)


@kernel()
def damper_coefficient(c1: float, c2: float, beta: float, r: float) -> float:
    """Eq. (2): c(r) = c1 + c2 tanh(beta r) (N s/m); F = c(r) pdot, no stored energy."""
    return c1 + c2 * math.tanh(beta * r)


@kernel()
def repulsor_gain(k: float, sigma: float, r_sq: float) -> float:
    """Eq. (3) as |F| / |p|: F = k_r p exp(-|p|^2 / 2 sigma^2), pushing away."""
    return k * math.exp(-r_sq / (2.0 * sigma * sigma))


@kernel()
def repulsor_energy(k: float, sigma: float, r_sq: float) -> float:
    """Eq. (3)'s energy k_r sigma^2 exp(-|p|^2 / 2 sigma^2) (J)."""
    return k * sigma * sigma * math.exp(-r_sq / (2.0 * sigma * sigma))


@kernel()
def joint_damper_torque(tau_max: float, width: float, dq: float) -> float:
    """Coulomb-like joint damping: -tau_max tanh(dq / width) (Nm); no stored energy."""
    return -tau_max * math.tanh(dq / width)


@kernel()
def joint_speed_brake(damping: float, dq_bound: float, dq: float) -> float:
    """-damping (|dq| - dq_bound) sign(dq) above the bound, 0 below it (Nm): a one-sided
    joint damper that keeps the joint off its speed limit; it only takes energy out."""
    excess = abs(dq) - dq_bound
    if excess <= 0.0:
        return 0.0
    return -damping * excess if dq > 0.0 else damping * excess


@kernel()
def limit_excess(lower: float, upper: float, q: float) -> float:
    """How far q is past the dead zone [lower, upper] (rad; negative below, 0 inside)."""
    return min(q - lower, 0.0) + max(q - upper, 0.0)


# --- the same laws over rows (compiled loops, for the classes) ---------------------------


@kernel()
def _spring_rows(k, fmax, p, out_force, out_energy):
    for i in range(p.shape[0]):
        r = math.sqrt(p[i, 0] ** 2 + p[i, 1] ** 2 + p[i, 2] ** 2)
        s = spring_scale(k, fmax, r)
        for j in range(3):
            out_force[i, j] = s * p[i, j]
        out_energy[i] = spring_energy(k, fmax, r)


@kernel()
def _damper_rows(c1, c2, beta, p, pdot, out_force):
    for i in range(p.shape[0]):
        r = math.sqrt(p[i, 0] ** 2 + p[i, 1] ** 2 + p[i, 2] ** 2)
        c = damper_coefficient(c1, c2, beta, r)
        for j in range(3):
            out_force[i, j] = c * pdot[i, j]


@kernel()
def _repulsor_rows(k, sigma, p, out_force, out_energy):
    for i in range(p.shape[0]):
        r_sq = p[i, 0] ** 2 + p[i, 1] ** 2 + p[i, 2] ** 2
        g = repulsor_gain(k, sigma, r_sq)
        for j in range(3):
            out_force[i, j] = g * p[i, j]
        out_energy[i] = repulsor_energy(k, sigma, r_sq)


@kernel()
def _joint_damper_rows(tau_max, width, dq, out):
    for i in range(dq.shape[0]):
        out[i] = joint_damper_torque(tau_max[i], width, dq[i])


@kernel()
def _joint_limit_rows(stiffness, lower, upper, q, out):
    energy = 0.0
    for i in range(q.shape[0]):
        e = limit_excess(lower[i], upper[i], q[i])
        out[i] = -stiffness * e
        energy += 0.5 * stiffness * e * e
    return energy


def _rows(p: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(p, dtype=float).reshape(-1, 3))


def _force_and_energy(law, p: np.ndarray, *params: float) -> tuple[np.ndarray, np.ndarray]:
    """(forces (n, 3), energies (n,)) of a compiled row law over displacements p."""
    p = _rows(p)
    force, energy = np.empty_like(p), np.empty(len(p))
    law(*params, p, force, energy)
    return force, energy


# --- the components ----------------------------------------------------------------------


class Component:
    """A virtual component: the force (n, 3) it applies for displacements p (n, 3) and
    their rates pdot (n, 3), and the energy (n,) it stores."""

    def force(self, p: np.ndarray, pdot: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError

    def energy(self, p: np.ndarray) -> np.ndarray:
        return np.zeros(len(_rows(p)))


class SaturatedSpring(Component):
    """Eq. (1): F = Fmax tanh(k |p| / Fmax) p / |p|; energy (Fmax^2/k) log cosh(k|p|/Fmax)."""

    def __init__(self, params: SaturatedSpringParams) -> None:
        self.k, self.fmax = params.k, params.fmax

    def force(self, p, pdot=None):
        return _force_and_energy(_spring_rows, p, self.k, self.fmax)[0]

    def energy(self, p):
        return _force_and_energy(_spring_rows, p, self.k, self.fmax)[1]


class VariableDamper(Component):
    """Eq. (2): F = c(|p|) pdot with c(|p|) = c1 + c2 tanh(beta |p|); stores no energy."""

    def __init__(self, params: DamperParams) -> None:
        self.c1, self.c2, self.beta = params.c1, params.c2, params.beta

    def coefficient(self, r: np.ndarray) -> np.ndarray:
        """c(|p|) (N s/m) at distances r."""
        return np.array([damper_coefficient(self.c1, self.c2, self.beta, float(x))
                         for x in np.ravel(r)])

    def force(self, p, pdot=None):
        p = _rows(p)
        pdot = np.zeros_like(p) if pdot is None else _rows(pdot)
        out = np.empty_like(p)
        _damper_rows(self.c1, self.c2, self.beta, p, pdot, out)
        return out


class GaussianRepulsor(Component):
    """Eq. (3): a repulsive sphere of energy k_r sigma^2 exp(-|p|^2 / 2 sigma^2).

    The force on a point at displacement p from the centre is k_r p exp(-|p|^2/2sigma^2),
    pointing away from the centre; with k_r = Fmax e^0.5 / sigma its magnitude peaks at
    Fmax where |p| = sigma.
    """

    def __init__(self, params: RepulsorParams) -> None:
        self.sigma = params.sigma
        self.fmax = params.fmax
        self.k = params.fmax * math.exp(0.5) / params.sigma

    def force(self, p, pdot=None):
        return _force_and_energy(_repulsor_rows, p, self.k, self.sigma)[0]

    def energy(self, p):
        return _force_and_energy(_repulsor_rows, p, self.k, self.sigma)[1]


class JointCoulombDamper:
    """Coulomb-like joint damping: tau = -tau_max tanh(dq / width); stores no energy."""

    def __init__(self, params: JointDampingParams) -> None:
        self.tau_max = np.array(params.max_torque, dtype=float)
        self.width = params.width

    def torque(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        out = np.empty(len(self.tau_max))
        _joint_damper_rows(self.tau_max, self.width, np.asarray(dq, dtype=float), out)
        return out

    def energy(self, q: np.ndarray) -> float:
        return 0.0


class JointLimitSpring:
    """Dead-zone springs: zero inside [q_min + margin, q_max - margin], linear beyond."""

    def __init__(self, params: JointLimitParams, q_min: np.ndarray, q_max: np.ndarray) -> None:
        self.stiffness = params.stiffness
        self.lower = np.asarray(q_min, dtype=float) + params.margin
        self.upper = np.asarray(q_max, dtype=float) - params.margin

    def _both(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        out = np.empty(len(self.lower))
        energy = _joint_limit_rows(self.stiffness, self.lower, self.upper,
                                   np.asarray(q, dtype=float), out)
        return out, energy

    def torque(self, q: np.ndarray, dq: np.ndarray | None = None) -> np.ndarray:
        return self._both(q)[0]

    def energy(self, q: np.ndarray) -> float:
        return self._both(q)[1]

