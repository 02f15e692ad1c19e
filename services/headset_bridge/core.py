"""The headset bridge's pure core: from validated hands to the robot's target.

It takes hands in the robot base frame (hand.py: every client's frame becomes one where it
enters the bridge; `on_frame` converts a frame of our protocol). Per frame: the palm pose
relative to the calibration anchor (robot base frame), low-pass filtered; the grasp pose
of the held object from its catalog entry (a generated grasp chosen again among the
object's kept candidates as the person turns it: GraspChooser); the hand velocity at
that grasp point from a Kalman filter; and the tracking state. Tracking is lost when the
headset says the hand is not tracked, when the palm joint is invalid, or when no frame
came for `lost_after_s`; the target then keeps its last pose and says tracking = false,
and the filters start afresh when the hand comes back.

A frame whose hand cannot be a hand is refused before the filters (`BridgeCore.refused`
says why; the target stays where it was, and tracking is lost if no good frame follows):
a palm or anchor pose that is not finite, not a rotation or out of the headset's range
(found where the frame entered), a palm too far from the robot base, or one that moved
faster than a hand moves. The hand's joints (for the controller's hand repulsors) come
with the target, each with whether the headset tracked it, when every tracked one lies
within a hand's span of the palm.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np

from services.headset_bridge.filters import HandVelocityKalman, PoseLowPass
from services.headset_bridge.hand import IDENTITY_POSE, Hand, hand_from_unity
from shared import messages as m
from shared.catalog import CatalogObject
from shared.geometry import matrix_to_pose
from shared.grasp_candidates import GraspChoices
from shared.headset import N_JOINTS, PALM, HandFrame, joint_faults
from shared.jit import kernel

NO_JOINTS = np.zeros((0, 3))  # a target without the hand's joints
NO_FLAGS = np.zeros(0, dtype=bool)


@dataclass(frozen=True)
class BridgeParams:
    """cutoff_hz: palm low-pass cut-off. accel_std (m/s^2), position_std (m): the
    velocity filter's noise model. lost_after_s: no frame for this long = tracking lost.

    Plausibility, before the filters: max_palm_distance_m, the farthest the palm may be
    from the robot base (the arm reaches 0.85 m; farther is a bad frame or a bad
    calibration); max_hand_speed (m/s), the fastest a palm may move between frames (a
    handing hand moves below 2 m/s; faster is a tracking glitch), judged over at least
    min_step_s (s), since frames can arrive bunched and a repeated time stamp has no
    time step at all. max_joint_distance_m: the farthest a joint may be from the palm (a
    hand spans about 0.2 m); a skeleton with one farther gives the target no joints.

    A generated grasp is chosen again when another of the object's kept candidates scores
    choice_margin more for the object's pose now, at most every choice_dwell_s (s)."""

    cutoff_hz: float = 5.0
    accel_std: float = 0.5
    position_std: float = 0.005
    lost_after_s: float = 0.2
    max_palm_distance_m: float = 5.0
    max_hand_speed: float = 10.0
    min_step_s: float = 0.01
    max_joint_distance_m: float = 0.3
    choice_margin: float = 0.02
    choice_dwell_s: float = 0.3


@dataclass(frozen=True)
class BridgeOutput:
    """Robot base frame: palm pose (4x4, filtered), the hand's velocity at the grasp point
    (3,) m/s, grasp pose of the held object (4x4), its twist (6,), whether the hand is
    tracked, the frame time, the hand's 26 joint positions (m) where the filtered palm
    puts them and whether the headset tracked each (no rows: no skeleton), how far
    (rad) the held object's grasp may tilt about its finger axis, and the grasp's width
    (m), depth (m, 0: not known) and which of the object's kept candidates it is (0: the
    catalog's grasp)."""

    palm: np.ndarray
    hand_velocity: np.ndarray
    grasp: np.ndarray
    grasp_twist: np.ndarray
    tracking: bool
    t: float
    joints: np.ndarray = field(default_factory=lambda: NO_JOINTS)
    joint_valid: np.ndarray = field(default_factory=lambda: NO_FLAGS)
    grasp_tilt: float = 0.0
    grasp_width: float = 0.0
    grasp_depth: float = 0.0
    grasp_choice: int = 0


@dataclass(frozen=True)
class HeldGrasp:
    """The grasp of the held object in the palm frame (4x4), its width (m), depth (m; 0:
    not known), tilt (rad) and which kept candidate it is (0: the catalog's grasp)."""

    in_palm: np.ndarray
    width: float
    depth: float
    tilt: float
    choice: int = 0

    @staticmethod
    def of(obj: CatalogObject) -> HeldGrasp:
        return HeldGrasp(obj.grasp_in_palm(), float(obj.grasp_width),
                         float(obj.grasp_depth or 0.0), math.radians(obj.grasp_tilt))


class GraspChooser:
    """Which of an object's kept generated grasps (shared.grasp_candidates.GraspChoices)
    the arm heads for as the person turns the object: the best for its first pose, then
    kept until another scores `margin` more, and changed at most every `dwell_s`: a
    choice that flickered between two grasps would pull the arm both ways."""

    def __init__(self, object_in_palm: np.ndarray, choices: GraspChoices, margin: float,
                 dwell_s: float) -> None:
        self.choices, self.margin, self.dwell_s = choices, margin, dwell_s
        self.object_in_palm = object_in_palm
        self.grasps = [HeldGrasp(self.object_in_palm @ pose, float(w), float(d),
                                 math.radians(float(tilt)), i)
                       for i, (pose, w, d, tilt) in enumerate(zip(
                           choices.poses, choices.widths, choices.depths, choices.tilts))]
        self.index: int | None = None
        self.changed_t = -math.inf
        self.changes = 0  # how often it chose again

    def choose(self, t: float, palm: np.ndarray) -> HeldGrasp:
        """The grasp for the palm at `palm` (4x4, base frame) at frame time `t`."""
        scores = self.choices.scores(palm @ self.object_in_palm)
        best = int(np.argmax(scores))
        if self.index is None:
            self.index, self.changed_t = best, t
        elif best != self.index and scores[best] > scores[self.index] + self.margin \
                and t - self.changed_t >= self.dwell_s:
            self.index, self.changed_t = best, t
            self.changes += 1
        return self.grasps[self.index]


def grasp_chooser(obj: CatalogObject, params: BridgeParams) -> GraspChooser | None:
    """A chooser for a generated grasp's object; None for a written grasp (one grasp)."""
    if obj.grasp_source != "generated":
        return None
    from shared.generated_grasps import choices

    return GraspChooser(obj.in_palm.matrix(), choices(obj), params.choice_margin,
                        params.choice_dwell_s)


@functools.cache
def load_kernels() -> None:
    """Load the compiled kernels of a frame's path (numba's cache, or compile them) once per
    process, at start-up: the first frame would otherwise wait about a second for them,
    and the frames behind it would arrive as a flood."""
    hand_from_unity(HandFrame(0, 0.0, "right", True, np.r_[0.0, 0, 0, 0, 0, 0, 1],
                              np.tile([0.0, 0, 0, 0, 0, 0, 1], (N_JOINTS, 1)),
                              np.zeros(N_JOINTS), np.ones(N_JOINTS, dtype=bool)))
    low_pass, velocity = PoseLowPass(), HandVelocityKalman()
    for t in (0.0, 0.01):
        low_pass.update(t, np.eye(4))
        velocity.update(t, np.eye(4)[:3, 3])
    _farthest(np.zeros((N_JOINTS, 3)), np.ones(N_JOINTS, dtype=bool))
    joint_faults(np.zeros((N_JOINTS, 7)), np.ones(N_JOINTS, dtype=bool), 1.0)  # decoding


class BridgeCore:
    def __init__(self, obj: CatalogObject, params: BridgeParams = BridgeParams()) -> None:
        load_kernels()
        self.params = params
        self.object = obj
        self.low_pass = PoseLowPass(params.cutoff_hz)
        self.velocity = HandVelocityKalman(params.accel_std, params.position_std)
        self.last: BridgeOutput | None = None
        self.last_frame_t: float | None = None
        self.refused: str | None = None  # why on_frame refused its frame (None: taken)
        self.refusals = 0  # frames refused so far
        self.skeleton_refused: str | None = None  # why the last frame's joints were left out
        self.skeleton_refusals = 0
        self._taken: tuple[float, np.ndarray] | None = None  # the last palm taken: (t, p)
        self._grasp_object: CatalogObject | None = None
        self._written: HeldGrasp | None = None
        self.chooser: GraspChooser | None = None

    def set_object(self, obj: CatalogObject) -> None:
        """The operator names another object: the target follows from the next frame."""
        self.object = obj

    def on_frame(self, frame: HandFrame, now: float | None = None) -> BridgeOutput | None:
        """on_hand for a frame of our protocol (Unity axes), converted where it enters."""
        return self.on_hand(hand_from_unity(frame), now)

    def on_hand(self, hand: Hand, now: float | None = None) -> BridgeOutput | None:
        """Fuse one hand (robot base frame), received at `now` on the bridge's clock
        (default: its capture time); None until the hand has been seen tracked once, and
        None for a frame refused as no hand (`refused` says why). The filters run on the
        headset's capture times; tracking timeouts on the bridge's own clock."""
        self.refused = self.skeleton_refused = None
        now = hand.t if now is None else now
        if not hand.tracked or not hand.valid[PALM]:
            return self._lost(now)
        t = float(hand.t)
        measured, reason = self._palm(hand, t)
        if reason is not None:
            self.refused = reason
            self.refusals += 1
            return None
        self._taken = (t, measured[:3, 3])
        in_palm = self._joints_in_palm(hand, measured)
        palm = self.low_pass.update(t, measured)
        held = self._held(t, palm)
        grasp = palm @ held.in_palm
        # The hand's velocity where it matters: at the held object's grasp point, which a
        # turn of the wrist moves even when the palm centre stays put.
        v = self.velocity.update(t, grasp[:3, 3])
        # The hand's rotation rate is not estimated: the target moves with the palm.
        twist = np.concatenate([v, np.zeros(3)])
        self.last_frame_t = now
        # The joints move with the filtered palm, as the grasp does: the repulsors keep
        # their place around the object the arm heads for.
        joints = in_palm @ palm[:3, :3].T + palm[:3, 3] if len(in_palm) else NO_JOINTS
        valid = np.asarray(hand.valid, dtype=bool) if len(in_palm) else NO_FLAGS
        self.last = BridgeOutput(palm, v, grasp, twist, True, t, joints, valid, held.tilt,
                                 held.width, held.depth, held.choice)
        return self.last

    def _joints_in_palm(self, hand: Hand, palm: np.ndarray) -> np.ndarray:
        """The hand's 26 joint positions in the measured palm's frame (m), or no rows for
        a skeleton with a tracked joint no hand has (farther than max_joint_distance_m
        from the palm; skeleton_refused says why). An untracked joint's row is kept, and
        flagged so by the hand's valid flags."""
        in_palm = (hand.joints[:, :3] - palm[:3, 3]) @ palm[:3, :3]
        farthest = _farthest(in_palm, np.asarray(hand.valid, dtype=bool))
        if farthest > self.params.max_joint_distance_m:
            self.skeleton_refused = (f"a joint {farthest:.3g} m from the palm, more than "
                                     f"{self.params.max_joint_distance_m:g} m")
            self.skeleton_refusals += 1
            return NO_JOINTS
        return in_palm

    def _palm(self, hand: Hand, t: float) -> tuple[np.ndarray, str | None]:
        """(the palm's measured pose in the robot base frame (4x4), None), or (None, why
        this frame's palm cannot be a hand's)."""
        if not math.isfinite(t):
            return None, f"frame time {t} is not finite"
        if hand.refused is not None:  # found where the frame entered (hand.py)
            return None, hand.refused
        palm = hand.palm
        p = palm[:3, 3]
        distance = math.hypot(*p.tolist())
        if distance > self.params.max_palm_distance_m:
            return None, (f"palm {distance:.3g} m from the robot base, more than "
                          f"{self.params.max_palm_distance_m:g} m")
        if self._taken is not None:
            t0, p0 = self._taken
            step = max(t - t0, self.params.min_step_s)  # a repeated or earlier time too
            moved = math.hypot(*(p - p0).tolist())
            if moved > self.params.max_hand_speed * step:
                return None, (f"palm moved {moved:.3g} m in {t - t0:.3g} s, faster than "
                              f"{self.params.max_hand_speed:g} m/s")
        return palm, None

    def _held(self, t: float, palm: np.ndarray) -> HeldGrasp:
        """The held object's grasp for the palm at `palm`: the written one, or the
        generated one chosen for the object's pose now."""
        if self._grasp_object is not self.object:
            self._grasp_object = self.object
            self._written = HeldGrasp.of(self.object)
            self.chooser = grasp_chooser(self.object, self.params)
        return self._written if self.chooser is None else self.chooser.choose(t, palm)

    def check(self, t: float) -> BridgeOutput | None:
        """Between frames, at `t` on the bridge's clock: after lost_after_s without a
        frame, tracking is lost."""
        if self.last is not None and self.last.tracking and self.last_frame_t is not None \
                and t - self.last_frame_t > self.params.lost_after_s:
            return self._lost(t)
        return None

    def lose(self, t: float) -> BridgeOutput:
        """The headset left: tracking is lost now (after the hand was seen)."""
        return self._lost(t)

    def _lost(self, t: float) -> BridgeOutput | None:
        self.low_pass.reset()
        self.velocity.reset()
        self._taken = None  # the hand may come back anywhere
        if self.last is None:
            return None
        self.last = replace(self.last, hand_velocity=np.zeros(3), grasp_twist=np.zeros(6),
                            tracking=False, t=t)
        return self.last


@kernel()
def _farthest(points, valid):
    """The largest norm (m) of the rows of points (n, 3) flagged valid (0 for none)."""
    farthest = 0.0
    for i in range(points.shape[0]):
        if valid[i]:
            x, y, z = points[i, 0], points[i, 1], points[i, 2]
            farthest = max(farthest, math.sqrt(x * x + y * y + z * z))
    return farthest


def joint_rows(out: BridgeOutput) -> np.ndarray:
    """The output's joints as a HandTarget carries them: rows (x, y, z, tracked)."""
    return np.column_stack([out.joints, out.joint_valid.astype(float)]) if len(out.joints) \
        else np.zeros((0, 4))



def hand_target(out: BridgeOutput | None, stamp: float, object_name: str) -> m.HandTarget:
    """The HandTarget the bridge publishes for `out`; for None (no hand seen yet) an
    untracked one, so that a lockstep tick is still answered."""
    if out is None:
        return m.HandTarget(stamp=stamp, grasp_pose=IDENTITY_POSE, twist=np.zeros(6),
                            palm_pose=IDENTITY_POSE, tracking=False, object=object_name)
    return m.HandTarget(stamp=stamp, grasp_pose=matrix_to_pose(out.grasp),
                        twist=out.grasp_twist, palm_pose=matrix_to_pose(out.palm),
                        tracking=out.tracking, object=object_name,
                        hand_joints=joint_rows(out), grasp_tilt=out.grasp_tilt,
                        grasp_width=out.grasp_width, grasp_depth=out.grasp_depth,
                        grasp_choice=out.grasp_choice)


class TargetMessages:
    """The bridge's HandTarget for each answer: built once per output (and held object),
    then the same message restamped while they stay (a lockstep tick, a heartbeat): the
    same bytes on the wire, without building and checking it again."""

    def __init__(self) -> None:
        self._made: tuple[BridgeOutput | None, str, m.HandTarget] | None = None

    def make(self, out: BridgeOutput | None, stamp: float, object_name: str) -> m.HandTarget:
        made = self._made
        if made is not None and made[0] is out and made[1] == object_name:
            target = made[2].restamped(stamp)
        else:
            target = hand_target(out, stamp, object_name)
        self._made = (out, object_name, target)
        return target
