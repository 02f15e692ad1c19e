"""The virtual components of the VMC interaction layer (Section III-A), as pure functions.

Every Cartesian component maps displacements P (n, 3) and their rates Pdot (n, 3) to the
forces (n, 3) it applies, and reports its stored energy (n,). Sign convention: for the
attractive pair components P = target - gripper, and the force acts on the gripper point
(so it pulls toward the target); for the repulsor P = point - centre and the force pushes
the point away. Joint-space components map (q, dq) to torques (7,). Adding a component
is adding a class with `force` and `energy`.
"""

from __future__ import annotations

import math
import operator

import numpy as np

from shared.params import (
    DamperParams,
    JointDampingParams,
    JointLimitParams,
    RepulsorParams,
    SaturatedSpringParams,
)

_EPS = 1e-12
_LOG2 = math.log(2.0)


def norms(p: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("ij,ij->i", p, p))


def _log_cosh(x: np.ndarray) -> np.ndarray:
    # log(cosh(x)) without overflow for large x.
    ax = np.abs(x)
    return ax + np.log1p(np.exp(-2.0 * ax)) - _LOG2


class SaturatedSpring:
    """Eq. (1): F = Fmax tanh(k |p| / Fmax) p / |p|.

    Energy: (Fmax^2 / k) log cosh(k |p| / Fmax), whose gradient is the force. Fmax = 0
    switches the spring off (the cooperative profile's second spring).
    """

    def __init__(self, params: SaturatedSpringParams) -> None:
        self.k, self.fmax = params.k, params.fmax

    def scale(self, r: np.ndarray) -> np.ndarray:
        """|F| / |p| at distances r, so that F = scale * p (the 1 kHz path uses this)."""
        if self.fmax == 0.0:
            return np.zeros_like(r)
        return self.fmax * np.tanh(self.k * r / self.fmax) / np.maximum(r, _EPS)

    def force(self, p: np.ndarray, pdot: np.ndarray | None = None) -> np.ndarray:
        return p * self.scale(norms(p))[:, None]

    def energy(self, p: np.ndarray) -> np.ndarray:
        if self.fmax == 0.0:
            return np.zeros(len(p))
        return (self.fmax**2 / self.k) * _log_cosh(self.k * norms(p) / self.fmax)


class VariableDamper:
    """Eq. (2): F = c(|p|) pdot with c(|p|) = c1 + c2 tanh(beta |p|); stores no energy."""

    def __init__(self, params: DamperParams) -> None:
        self.c1, self.c2, self.beta = params.c1, params.c2, params.beta

    def coefficient(self, r: np.ndarray) -> np.ndarray:
        """c(|p|) (N s/m) at distances r."""
        return self.c1 + self.c2 * np.tanh(self.beta * r)

    def force(self, p: np.ndarray, pdot: np.ndarray) -> np.ndarray:
        return pdot * self.coefficient(norms(p))[:, None]

    def energy(self, p: np.ndarray) -> np.ndarray:
        return np.zeros(len(p))


class GaussianRepulsor:
    """Eq. (3): a repulsive sphere of energy k_r sigma^2 exp(-|p|^2 / 2 sigma^2).

    The force on a point at displacement p from the centre is k_r p exp(-|p|^2/2sigma^2),
    pointing away from the centre; with k_r = Fmax e^0.5 / sigma its magnitude peaks at
    Fmax where |p| = sigma.
    """

    def __init__(self, params: RepulsorParams) -> None:
        self.sigma = params.sigma
        self.fmax = params.fmax
        self.k = params.fmax * math.exp(0.5) / params.sigma
        self._minus_two_sigma_sq = -(2.0 * self.sigma**2)

    def _gauss(self, p: np.ndarray) -> np.ndarray:
        # x / -c is -x / c to the bit, one array operation fewer.
        return np.exp(np.einsum("ij,ij->i", p, p) / self._minus_two_sigma_sq)

    def force(self, p: np.ndarray, pdot: np.ndarray | None = None) -> np.ndarray:
        return p * (self.k * self._gauss(p))[:, None]

    def energy(self, p: np.ndarray) -> np.ndarray:
        return self.k * self.sigma**2 * self._gauss(p)


class JointCoulombDamper:
    """Coulomb-like joint damping: tau = -tau_max tanh(dq / width); stores no energy."""

    def __init__(self, params: JointDampingParams) -> None:
        self.tau_max = np.array(params.max_torque)
        self.width = params.width
        self._minus_tau_max = -self.tau_max

    def torque(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        return self._minus_tau_max * np.tanh(dq / self.width)

    def energy(self, q: np.ndarray) -> float:
        return 0.0


class JointLimitSpring:
    """Dead-zone springs: zero inside [q_min + margin, q_max - margin], linear beyond."""

    def __init__(self, params: JointLimitParams, q_min: np.ndarray, q_max: np.ndarray) -> None:
        self.stiffness = params.stiffness
        self.lower = np.asarray(q_min) + params.margin
        self.upper = np.asarray(q_max) - params.margin
        self._bounds = (self.lower.tolist(), self.upper.tolist())
        self.zero_torque = -self.stiffness * np.zeros(len(self.lower))  # torque(q) inside
        self.zero_torque.flags.writeable = False

    def _excess(self, q: np.ndarray) -> np.ndarray:
        return np.minimum(q - self.lower, 0.0) + np.maximum(q - self.upper, 0.0)

    def inside(self, q: np.ndarray) -> bool:
        """Every joint strictly inside its dead zone, where the torque is zero_torque (most
        ticks; cheaper to check on 7 floats than to compute). NaN is not inside."""
        lower, upper = self._bounds
        values = q.tolist()
        return all(map(operator.lt, lower, values)) and all(map(operator.lt, values, upper))

    def torque(self, q: np.ndarray, dq: np.ndarray | None = None) -> np.ndarray:
        return -self.stiffness * self._excess(q)

    def energy(self, q: np.ndarray) -> float:
        e = self._excess(q)
        return float(0.5 * self.stiffness * np.dot(e, e))
