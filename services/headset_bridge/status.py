"""What the person holding the object is shown on the page: the handover's state."""

from __future__ import annotations

from shared.messages import BRING_CLOSER

HANDOVER_STATES = ("not calibrated", "calibrating", "waiting", "approaching", "grasping",
                   "done", "tracking lost", "bring closer")
STATE_TEXT = {
    "not calibrated": "Not calibrated: press a calibrate button",
    "calibrating": "Calibrating",
    "waiting": "Waiting for the robot",
    "approaching": "The robot is coming for the object",
    "grasping": "Grasping: hold still",
    "done": "Done: let go",
    "tracking lost": "Tracking lost: show your hand",
    "bring closer": "Bring the object closer to the gripper",
}


def handover_state(calibrated: bool, calibrating: bool, tracking: bool | None,
                   has_preview: bool, gripper_phase: str | None,
                   gripper_request: str = "") -> str:
    """What the person is shown: the first that holds of calibration, the gripper
    module's phase (closing: grasping, grasped: done), lost tracking, the module's
    request (bring_closer: its approach stalled, the object may be out of reach, or the
    cooperative robot stopped short of it, as it does by design), and the
    preview. tracking: None before the hand was ever seen."""
    if calibrating:
        return "calibrating"
    if not calibrated:
        return "not calibrated"
    if gripper_phase == "grasped":
        return "done"
    if gripper_phase == "closing":
        return "grasping"
    if tracking is False:
        return "tracking lost"
    if gripper_request == BRING_CLOSER:
        return "bring closer"
    return "approaching" if has_preview and tracking else "waiting"
