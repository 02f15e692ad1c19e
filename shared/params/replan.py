"""The re-planning baseline's parameters (services.replan.core)."""

from __future__ import annotations

from dataclasses import dataclass

from shared.params.loader import _require, _require_positive


@dataclass(frozen=True)
class ReplanParams:
    """The re-planning baseline (in the style of Yang et al. 2021; services.replan.core).

    Every replan_period_s (s) it re-plans toward the latest grasp pose: first to a
    pre-grasp pregrasp_distance (m) short of it along the grasp approach (z) axis, then in
    to the grasp pose, then it closes the fingers. Each plan is a resolved-rate step:
    gain (1/s) on the pose error, the TCP speed capped at max_speed (m/s) and
    max_rotation_speed (rad/s), approach_speed (m/s) while moving in, and every joint
    within velocity_fraction of the Franka velocity limit. The plan becomes torques by
    joint impedance (stiffness Nm/rad, damping Nm s/rad) plus gravity. A stage ends when
    the position error is below its tolerance (m) and the angle below its own (deg); the
    pre-grasp stage also ends when the arm has come no closer to it for stall_s (s).
    symmetric_grasp: as the controller's, each plan takes the grasp or its half turn
    about the approach axis, whichever leaves joint 7 the more room.
    grasp_tilt: as the controller's, each plan tilts the grasp about its finger axis
    toward the TCP's, within the held object's grasp_tilt (HandTarget.grasp_tilt).
    """

    replan_period_s: float = 0.1
    pregrasp_distance: float = 0.20
    gain: float = 3.0
    max_speed: float = 0.5
    max_rotation_speed: float = 1.5
    approach_speed: float = 0.15
    # Joints planned well under their speed limits: the Franka's impedance overshoots the
    # planned speed, and a joint past its limit trips the joint-speed reflex
    # (docs/tuning.md, the re-planning baseline).
    velocity_fraction: float = 0.6
    pregrasp_tolerance: float = 0.02
    pregrasp_angle_deg: float = 10.0
    grasp_tolerance: float = 0.01
    grasp_angle_deg: float = 5.0
    stall_s: float = 1.0
    dls_lambda: float = 0.05
    nullspace_gain: float = 0.5
    stiffness: tuple[float, ...] = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
    damping: tuple[float, ...] = (50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0)
    symmetric_grasp: bool = False
    grasp_tilt: bool = False

    def __post_init__(self) -> None:
        _require_positive(self, "replan_period_s", "pregrasp_distance", "gain", "max_speed",
                          "max_rotation_speed", "approach_speed", "pregrasp_tolerance",
                          "pregrasp_angle_deg", "grasp_tolerance", "grasp_angle_deg", "stall_s")
        _require(0 < self.velocity_fraction <= 1, "velocity_fraction",
                 self.velocity_fraction, "must be in (0, 1]")
        _require(self.gain * self.replan_period_s < 1.0, "gain", self.gain,
                 "gain * replan_period_s must stay below 1 (one plan must not overshoot)")
        _require(self.dls_lambda >= 0 and self.nullspace_gain >= 0, "dls_lambda",
                 self.dls_lambda, "dls_lambda and nullspace_gain must be >= 0")
        for name in ("stiffness", "damping"):
            value = getattr(self, name)
            _require(len(value) == 7 and min(value) >= 0, name, value, "needs 7 values >= 0")
