"""The force laws of Section III-A at known points (eq. 1-3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.controller.components import (
    GaussianRepulsor,
    JointCoulombDamper,
    JointLimitSpring,
    SaturatedSpring,
    VariableDamper,
)
from shared.params import (
    DamperParams,
    JointDampingParams,
    JointLimitParams,
    RepulsorParams,
    SaturatedSpringParams,
)


def along_x(distances) -> np.ndarray:
    return np.array([[d, 0.0, 0.0] for d in distances])


def magnitudes(forces: np.ndarray) -> np.ndarray:
    return np.linalg.norm(forces, axis=1)


def test_saturated_spring_is_linear_near_zero_and_saturates_at_fmax():
    spring = SaturatedSpring(SaturatedSpringParams(k=40.0, fmax=20.0))
    f = magnitudes(spring.force(along_x([1e-4, 0.05, 5.0, 50.0])))
    assert f[0] == pytest.approx(40.0 * 1e-4, rel=1e-6)  # F ~ k|p| for small |p|
    assert f[1] == pytest.approx(20.0 * math.tanh(40.0 * 0.05 / 20.0))  # eq. (1) itself
    assert f[2] == pytest.approx(20.0, rel=1e-6)
    assert f[3] <= 20.0 and f[3] == pytest.approx(20.0)
    assert np.all(np.diff(f) > 0)


def test_saturated_spring_pulls_toward_the_target():
    spring = SaturatedSpring(SaturatedSpringParams(k=40.0, fmax=20.0))
    p = np.array([[0.1, -0.2, 0.3]])  # target - gripper
    f = spring.force(p)[0]
    assert np.dot(f, p[0]) > 0
    assert np.allclose(np.cross(f, p[0]), 0.0, atol=1e-12)


def test_switched_off_spring_gives_no_force_and_no_energy():
    spring = SaturatedSpring(SaturatedSpringParams(k=80.0, fmax=0.0))
    p = along_x([0.0, 0.1, 1.0])
    assert np.all(spring.force(p) == 0.0)
    assert np.all(spring.energy(p) == 0.0)


def test_repulsive_force_peaks_at_fmax_at_sigma():
    rep = GaussianRepulsor(RepulsorParams(fmax=6.0, sigma=0.06, gamma=0.23))
    assert rep.k == pytest.approx(6.0 * math.exp(0.5) / 0.06)
    r = np.linspace(0.001, 0.3, 3000)
    f = magnitudes(rep.force(along_x(r)))
    assert r[np.argmax(f)] == pytest.approx(0.06, abs=2e-4)
    assert f.max() == pytest.approx(6.0, rel=1e-4)
    assert magnitudes(rep.force(along_x([0.06])))[0] == pytest.approx(6.0, rel=1e-12)


def test_repulsive_force_pushes_away_from_the_centre():
    rep = GaussianRepulsor(RepulsorParams(fmax=6.0, sigma=0.06, gamma=0.23))
    p = np.array([[0.03, 0.04, -0.02]])  # point - centre
    assert np.dot(rep.force(p)[0], p[0]) > 0


def test_damping_coefficient_stays_within_c1_and_c1_plus_c2():
    damper = VariableDamper(DamperParams(c1=5.0, c2=10.0, beta=10.0))
    r = np.linspace(0.0, 5.0, 500)
    c = damper.coefficient(r)
    assert c[0] == pytest.approx(5.0)
    assert np.all(c >= 5.0) and np.all(c <= 15.0)
    assert c[-1] == pytest.approx(15.0, rel=1e-6)
    assert np.all(np.diff(c) >= 0)


def test_damper_force_is_c_times_the_displacement_rate():
    damper = VariableDamper(DamperParams(c1=5.0, c2=10.0, beta=10.0))
    p = along_x([0.1])
    pdot = np.array([[0.0, 0.2, -0.1]])
    c = 5.0 + 10.0 * math.tanh(10.0 * 0.1)
    assert np.allclose(damper.force(p, pdot), c * pdot)


@pytest.mark.parametrize(
    "component",
    [
        SaturatedSpring(SaturatedSpringParams(k=40.0, fmax=20.0)),
        SaturatedSpring(SaturatedSpringParams(k=150.0, fmax=8.0)),
        GaussianRepulsor(RepulsorParams(fmax=6.0, sigma=0.06, gamma=0.23)),
    ],
    ids=["main spring", "snap spring", "repulsor"],
)
def test_cartesian_force_is_minus_the_energy_gradient(component, rng):
    # Attractive springs: P = target - gripper, so the force on the gripper is +dE/dP.
    # Repulsor: P = point - centre, so the force on the point is -dE/dP.
    sign = -1.0 if isinstance(component, GaussianRepulsor) else 1.0
    h = 1e-7
    for p in rng.normal(0.0, 0.1, size=(20, 3)):
        grad = np.zeros(3)
        for i in range(3):
            dp = np.zeros(3)
            dp[i] = h
            grad[i] = (component.energy((p + dp)[None])[0]
                       - component.energy((p - dp)[None])[0]) / (2 * h)
        assert np.allclose(component.force(p[None])[0], sign * grad, atol=1e-6)


def test_joint_damping_opposes_motion_and_is_bounded():
    damper = JointCoulombDamper(JointDampingParams(max_torque=(1, 1, 1, 1, 0.5, 0.5, 0.5),
                                                   width=0.5))
    dq = np.array([10.0, -10.0, 0.01, 0.0, 3.0, -0.2, 0.5])
    tau = damper.torque(np.zeros(7), dq)
    assert np.all(tau * dq <= 0)
    assert np.all(np.abs(tau) <= [1, 1, 1, 1, 0.5, 0.5, 0.5])
    assert tau[0] == pytest.approx(-1.0, rel=1e-6)


def test_joint_limit_springs_act_only_within_the_margin():
    q_min, q_max = -np.ones(7), np.ones(7)
    spring = JointLimitSpring(JointLimitParams(stiffness=100.0, margin=0.3), q_min, q_max)
    q = np.array([0.0, 0.69, 0.8, -0.8, 1.2, -1.1, 0.5])
    tau = spring.torque(q)
    assert tau[0] == 0.0 and tau[1] == 0.0 and tau[6] == 0.0
    assert tau[2] == pytest.approx(-100.0 * 0.1)
    assert tau[3] == pytest.approx(100.0 * 0.1)
    assert tau[4] == pytest.approx(-100.0 * 0.5)
    assert spring.energy(q) == pytest.approx(0.5 * 100.0 * (0.01 + 0.01 + 0.25 + 0.16))
