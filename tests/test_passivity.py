"""Passivity (Section III-B): with a fixed target and exact gravity compensation, the
kinetic plus stored virtual energy of the arm never increases.

Both the controller and MuJoCo work from the same URDF, so the controller's gravity
torques cancel MuJoCo's gravity exactly (checked below to 1e-9 Nm). What is left acting on
the arm is conservative (springs, repulsor, joint-limit springs) or dissipative (virtual
dampers, joint damping, MuJoCo's joint damping), so E = T + V can only fall. The torque is
held for each 1 ms physics step (zero-order hold), which in general can inject energy of
order dt^2 times the stiffness per step; with these stiffnesses that is below 1e-6 J per
step, so the test allows 1e-6 J of increase per step and 1e-5 J overall, against an initial
energy of about 16 J. (Measured: no step increases the energy at all.)
"""

from __future__ import annotations

import mujoco
import numpy as np

from services.controller.core import Target, TorqueLimiter, VmcController
from services.simbot.core import SimRobot
from shared.params import SimbotParams
from tests.conftest import offset_goal

STEP_TOL_J = 1e-6
TOTAL_TOL_J = 1e-5


def test_kinetic_plus_virtual_energy_never_increases(profile, kinematics):
    ctrl = VmcController(profile.controller, kinematics)
    limiter = TorqueLimiter()
    sim = SimRobot(SimbotParams())
    goal = offset_goal(kinematics)
    palm = goal[:3, 3] + np.array([0.05, 0.0, -0.05])  # repulsor close enough to act
    target = ctrl.prepare(Target(goal, np.zeros(6), palm, np.eye(3)), sim.q)
    energy = []
    for k in range(5000):  # 5 s at 1 kHz
        out = ctrl.step(sim.q, sim.dq, sim.width, target, True, 0.1, 0.0, True)
        if k == 0:
            limiter.reset(out.gravity)
        tau, _ = limiter.limit(out.tau_request)
        energy.append(sim.kinetic_energy() + out.energy)
        sim.step(tau)
    energy = np.array(energy)
    rises = np.diff(energy)
    assert energy[0] > 5.0, "the test must start with energy stored in the springs"
    assert rises.max() <= STEP_TOL_J
    assert (energy - np.minimum.accumulate(energy)).max() <= TOTAL_TOL_J
    assert energy[-1] < 0.01 * energy[0]  # and it is dissipated, not just kept


def test_controller_gravity_matches_the_simulator_exactly(kinematics):
    sim = SimRobot(SimbotParams())
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = np.array(SimbotParams().start_q) + rng.normal(0.0, 0.3, 7)
        sim.reset(q, 0.08)
        mujoco.mj_forward(sim.model, sim.data)
        bias = sim.data.qfrc_bias[sim.ids.arm_dof]
        _, _, gravity = kinematics.update(sim.q, sim.width)
        assert np.allclose(gravity, bias, atol=1e-9)
