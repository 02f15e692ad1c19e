"""A hand as the bridge holds it: in the robot base frame, robot axes.

Every client's frame becomes a `Hand` once, where it enters the bridge, and what follows
(the core's target, the published skeleton) reads only that:
- a frame of our UDP protocol (Unity axes, shared/headset.py) by `hand_from_unity`, through
  the anchor it carries;
- a hand of the page or of HTS, which their edges (webxr.py, hts.py) give in robot axes in
  the headset's own frame (a `HeadsetHand`), by `HeadsetHand.relative_to` the calibrated
  anchor. Such a hand meets Unity axes only when a capture stores it as our protocol's
  frame (`HeadsetHand.unity_frame`).

A hand whose anchor or palm, in the headset's frame, is no pose of a hand (not finite, not
a rotation, beyond the headset's range) has no palm and says why in `refused`; the core
refuses it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from shared.geometry import matrices_to_quats
from shared.headset import (
    INDEX_TIP,
    MAX_RANGE_M,
    N_JOINTS,
    PALM,
    THUMB_TIP,
    HandFrame,
    matrix_to_unity_pose,
    relative_poses_to_anchor,
    unity_pose_to_matrix,
)

IDENTITY_POSE = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


@dataclass(frozen=True, eq=False)
class _Joints:
    """What a headset says of one hand: seq, t (s, headset clock), hand ("left" or
    "right"), tracked; the 26 OpenXR joints (`joints`, as each subclass says), their radii
    (26,) m and whether the headset tracked each (valid, (26,))."""

    seq: int
    t: float
    hand: str
    tracked: bool
    joints: np.ndarray
    radii: np.ndarray
    valid: np.ndarray


@dataclass(frozen=True, eq=False)
class Hand(_Joints):
    """One hand frame in the robot base frame. joints: (26, 7) OpenXR joint poses
    (position m, quaternion x y z w with w >= 0). palm: the palm's pose (4x4) when the hand
    is tracked with a valid palm that is a hand's, else None; refused: why the anchor or
    the palm is no hand's (None: they are)."""

    palm: np.ndarray | None = None
    refused: str | None = None


def untracked(hand: str, seq: int, t: float) -> Hand:
    """A frame in which the headset sees no hand: `hand` is not tracked."""
    return Hand(seq, t, hand, False, np.tile(IDENTITY_POSE, (N_JOINTS, 1)),
                np.zeros(N_JOINTS), np.zeros(N_JOINTS, dtype=bool))


# --- our protocol's frames (Unity axes) ----------------------------------------------------

def hand_from_unity(frame: HandFrame) -> Hand:
    """A frame of our protocol in the robot base frame: its 26 joints relative to the
    anchor it carries, in one batch (relative_poses_to_anchor), and the palm as a 4x4."""
    problem, inverse = _unity_anchor(np.asarray(frame.anchor, dtype=float).tobytes())
    if problem is not None:
        return Hand(frame.seq, frame.t, frame.hand, frame.tracked,
                    np.tile(IDENTITY_POSE, (N_JOINTS, 1)), frame.radii, frame.valid,
                    refused=problem)
    # The joints of an untracked or refused frame may be anything: they are not read (the
    # compiled conversion gives NaN for them, without a warning).
    joints = relative_poses_to_anchor(frame.anchor, frame.joints)
    palm = problem = None
    if frame.tracked and frame.valid[PALM]:
        problem = _pose_problem("palm", frame.joints[PALM])
        if problem is None:
            palm = inverse @ unity_pose_to_matrix(frame.joints[PALM])
    return Hand(frame.seq, frame.t, frame.hand, frame.tracked, joints, frame.radii,
                frame.valid, palm, problem)


@lru_cache(maxsize=16)
def _unity_anchor(key: bytes) -> tuple[str | None, np.ndarray | None]:
    """(why the anchor (7,) float64 bytes is no pose, None) or (None, the inverse of its
    robot-axes 4x4): an anchor stays put for a session, so this is done once per anchor."""
    anchor = np.frombuffer(key)
    problem = _pose_problem("anchor", anchor)
    if problem is not None:
        return problem, None
    inverse = np.linalg.inv(unity_pose_to_matrix(anchor))
    inverse.flags.writeable = False  # shared by every frame with this anchor
    return None, inverse


def _pose_problem(name: str, pose: np.ndarray) -> str | None:
    """Why a headset pose (7,) (Unity frame) is no hand's or anchor's, or None. The
    decoders check the same; a frame built some other way gets here too."""
    v = np.asarray(pose, dtype=float).tolist()
    if len(v) != 7 or not all(map(math.isfinite, v)):
        return f"{name} pose is not 7 finite numbers"
    norm = math.hypot(*v[3:])
    if abs(norm - 1.0) > 0.01:
        return f"{name} quaternion norm {norm:.4g}, expected 1"
    return _range_problem(name, v[:3])


def _range_problem(name: str, position) -> str | None:
    distance = math.hypot(*position)
    if distance > MAX_RANGE_M:
        return (f"{name} {distance:.3g} m from the headset's origin, more than "
                f"{MAX_RANGE_M:g} m")
    return None


# --- the page's and HTS's hands (robot axes, the headset's frame) --------------------------

@dataclass(frozen=True, eq=False)
class HeadsetHand(_Joints):
    """A hand as a client without a spatial anchor saw it (the page, HTS), in the
    headset's own frame, robot axes. joints: (26, 4, 4) OpenXR joint poses (m)."""

    def fingertips(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(thumb tip, index tip) positions (m, headset frame), for pinches; None when the
        hand is not tracked or either tip is invalid."""
        if not self.tracked or not (self.valid[THUMB_TIP] and self.valid[INDEX_TIP]):
            return None
        return self.joints[THUMB_TIP, :3, 3], self.joints[INDEX_TIP, :3, 3]

    def relative_to(self, anchor: np.ndarray) -> Hand:
        """This hand in the robot base frame; anchor: the base's pose in the headset frame
        (4x4, robot axes, from calibration). Its palm is refused beyond the headset's
        range, as our protocol's is."""
        joints = np.linalg.inv(anchor) @ self.joints
        poses = np.concatenate([joints[:, :3, 3], matrices_to_quats(joints[:, :3, :3])],
                               axis=1)
        palm = problem = None
        if self.tracked and self.valid[PALM]:
            problem = (_range_problem("anchor", anchor[:3, 3].tolist())
                       or _range_problem("palm", self.joints[PALM, :3, 3].tolist()))
            if problem is None:
                palm = joints[PALM]
        return Hand(self.seq, self.t, self.hand, self.tracked, poses, self.radii,
                    self.valid, palm, problem)

    def unity_frame(self, anchor: np.ndarray) -> HandFrame:
        """This hand as our protocol's frame (Unity axes, the headset's frame), with the
        anchor (4x4, robot axes): how a capture stores a client's hands."""
        return HandFrame(seq=self.seq, t=self.t, hand=self.hand, tracked=self.tracked,
                         anchor=matrix_to_unity_pose(anchor),
                         joints=matrix_to_unity_pose(self.joints), radii=self.radii,
                         valid=self.valid)
