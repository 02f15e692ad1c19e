"""The Gripper Control Module's parameters (Section III-C)."""

from __future__ import annotations

from dataclasses import dataclass

from shared.params.loader import _require, _require_nonnegative, _require_positive


@dataclass(frozen=True)
class GripperModuleParams:
    """The Gripper Control Module (Section III-C).

    Active when the hand is slower than activate_speed (m/s) and every pair is closer
    than activate_distance (m); then alpha falls from the controller's alpha to 0 at
    alpha_rate (m/s); the fingers close once the module has been active for
    close_after_s (s) and every pair is closer than close_distance (m). The grasp closes
    at grasp_speed (m/s) with grasp_force (N) and succeeds when the fingers stop on
    something at least min_object_width (m) wide; reopening goes to open_width at
    open_speed.

    A blocked approach (a finger resting on the object instead of beside it): active
    with alpha at 0 for close_after_s, the hand still, and the largest pair distance above
    blocked_distance (m) and no more than blocked_progress (m) closer than it was
    blocked_window_s (s) ago, with the three pair distances alike (the smallest within
    blocked_spread of the largest, as a fraction of it). The module then backs off
    (alpha back to its open value for backoff_s, s) and approaches again, at most
    max_backoffs times; after that it closes as before. blocked_distance = 0 turns this
    off. With search_step (m), each back-off also shifts the target sideways along the
    finger travel, +search_step then -search_step: an object farther to one side than
    the headset says (a finger on its edge) is found on one of the two. With miss_depth
    (m), the grasp after the first that closed on nothing goes this much deeper along the
    approach before any shift across the pads (gripper.core, `_missed`). A block while the
    controller's joint-limit springs push with more than limit_torque (Nm) on some joint
    may be the arm at its limits rather than a finger on the object: the back-off then
    keeps the shift it had (a new shift can move the fingers off a thin handle), and a
    second such block closes there (the arm's own stop). With contact_torque (Nm, 0:
    off), a block within close_distance is a finger on the object only while the
    robot's external torque (JointState.tau_ext) exceeds it on some joint: with nothing
    pressing there is no block to tell, and the module closes without waiting for the
    approach to settle. (Farther out it backs off either way: a fresh approach is what
    comes closer.)

    A stalled approach: approaching, the hand still and the pairs not within
    activate_distance, and the largest pair no more than stall_progress (m) closer in
    stall_window_s (s). The module escalates, one step per stall: it re-seeds the
    pre-grasp nearer the object (alpha reseed_alpha, m, instead of the open offset, until
    the hand moves: a grasp within reach can have its pre-grasp out of it, 10 cm behind
    the grasp, when the gripper must point back at the robot); then asks the controller
    for a null-space
    push away from the joint limits for posture_s (s, ControllerParams.posture); then asks
    the person to bring the object closer (`request`, shown on the headset), and waits. A
    hand that moves or is lost, a close or a grasp starts again from the first step.
    stall_window_s = 0 turns this off. lost_reset_s (s, 0: off): active, a hand untracked
    this long sends the module back to approach (it may reappear elsewhere unseen).
    closing_move_s (s): closing, the hand must move (|v_h| >= activate_speed) this long
    before the fingers reopen, so that one noisy speed estimate of a still hand does not
    reopen them and drop the object (docs/reliability.md).

    ask_short_s (s, 0: off): the cooperative robot, which stops short of the object by
    design (the paper's profile: the second spring's force is zero), asks the person to
    bring the object closer once it has been active for close_after_s with alpha at 0,
    the hand still and not every pair within close_distance; and again every
    ask_short_s while the answers bring it closer. A hand moving while asked, no pair
    farther than when asked, is the answer (the module stays active). An answer that
    did not bring it closer leaves the back-off and closing rules to act.

    preshape_margin (m, 0: off): while approaching, the fingers open only to the held
    object's grasp width (the catalog's) plus this margin, at most open_width, so that
    the grasp closes over the margin instead of the whole opening (the Franka Hand's
    fingers close at 0.1 m/s at most). For the calibration they open fully.
    """

    activate_speed: float = 0.05
    activate_distance: float = 0.10
    close_distance: float = 0.05
    close_after_s: float = 1.0
    alpha_rate: float = 0.10
    grasp_speed: float = 0.1
    grasp_force: float = 20.0
    min_object_width: float = 0.005
    open_width: float = 0.08
    open_speed: float = 0.1
    blocked_distance: float = 0.0
    blocked_progress: float = 0.002
    blocked_window_s: float = 0.25
    blocked_spread: float = 0.5
    backoff_s: float = 0.5
    max_backoffs: int = 2
    search_step: float = 0.0
    miss_depth: float = 0.0
    limit_torque: float = 0.5
    contact_torque: float = 0.0
    stall_window_s: float = 0.0
    stall_progress: float = 0.01
    reseed_alpha: float = 0.02
    posture_s: float = 2.0
    lost_reset_s: float = 0.0
    closing_move_s: float = 0.05
    ask_short_s: float = 0.0
    preshape_margin: float = 0.0

    def preshape_width(self, grasp_width: float | None) -> float:
        """The width the fingers open to while approaching an object grasped at
        `grasp_width` (m; None: not known): open_width, or with preshape_margin that
        width plus the margin, at most open_width."""
        if self.preshape_margin <= 0.0 or grasp_width is None:
            return self.open_width
        return min(self.open_width, grasp_width + self.preshape_margin)

    def grasp_band(self, grasp_width: float | None) -> tuple[float, float, float]:
        """The grasp command's (width, epsilon_inner, epsilon_outer): the fingers stopped
        between min_object_width (for a thinner known grasp, 60 % of its width: a 6 mm
        wrench reads 5 mm, squeezed) and open_width mean something is held."""
        low = self.min_object_width if grasp_width is None \
            else min(self.min_object_width, 0.6 * grasp_width)
        width = 0.5 * (low + self.open_width)
        return width, width - low, self.open_width - width

    def __post_init__(self) -> None:
        _require_nonnegative(self, "blocked_distance", "blocked_progress", "blocked_window_s",
                             "blocked_spread", "backoff_s", "max_backoffs", "search_step",
                             "miss_depth",
                             "limit_torque", "contact_torque", "stall_window_s", "stall_progress",
                             "reseed_alpha", "posture_s", "lost_reset_s", "closing_move_s",
                             "ask_short_s", "preshape_margin")
        _require_positive(self, "activate_speed", "activate_distance", "close_distance",
                          "alpha_rate", "grasp_speed", "grasp_force", "open_speed",
                          "min_object_width")
        _require(self.close_after_s >= 0, "close_after_s", self.close_after_s, ">= 0")
        _require(self.miss_depth <= 0.03, "miss_depth", self.miss_depth,
                 "<= 0.03 m (deeper, the hand's body meets the object)")
        _require(self.close_distance <= self.activate_distance, "close_distance",
                 self.close_distance, "must not exceed activate_distance")
        _require(self.min_object_width < self.open_width <= 0.08, "open_width",
                 self.open_width, "must be in (min_object_width, 0.08] m")
        _require(max(self.grasp_speed, self.open_speed) <= 0.1, "grasp_speed",
                 self.grasp_speed, "the Franka Hand moves at most 0.1 m/s")
        _require(self.grasp_force <= 140.0, "grasp_force", self.grasp_force, "<= 140 N")
