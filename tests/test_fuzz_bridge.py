"""Fuzzing the bridge downstream of a decode: BridgeCore and its filters.

Frames of valid structure with extreme values (positions of 1e300 m, jumps of kilometres
between frames, zero, tiny, huge and backward time steps, quaternions that are not unit)
go through BridgeCore with numpy's floating-point errors raised. Nothing raises; every
output is finite and publishable (HandTarget) with the palm within reach; a hand that
cannot be a hand (beyond the robot's workspace, faster than a hand) is refused, counted
with its reason, and never reaches the target.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.headset_bridge.core import BridgeCore, BridgeParams
from services.headset_bridge.filters import MAX_POSITION_M, HandVelocityKalman, PoseLowPass
from shared import headset as hs
from shared import messages as m
from shared.catalog import load_catalog
from shared.geometry import axis_angle_to_matrix, make_pose, matrix_to_pose, quat_to_matrix
from tests.fuzzing import FUZZ, NUMPY_RAISE, nasty_floats, unit_quaternions

CATALOG = load_catalog()
PARAMS = BridgeParams()
ANCHOR = hs.matrix_to_unity_pose(make_pose(np.array([1.5, 0.2, -0.9]),
                                           axis_angle_to_matrix([0, 0, 1], 2.0)))
PALM = make_pose(np.array([0.55, 0.1, 0.3]), axis_angle_to_matrix([0, 1, 0], math.pi))
FRAMES = settings(FUZZ, max_examples=120)


def frame(t: float, palm_robot: np.ndarray = PALM, anchor=ANCHOR, tracked: bool = True,
          palm_unity=None) -> hs.HandFrame:
    joints = np.tile([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], (hs.N_JOINTS, 1))
    joints[hs.PALM] = (hs.robot_to_headset(anchor, palm_robot) if palm_unity is None
                       else palm_unity)
    return hs.HandFrame(seq=0, t=t, hand="right", tracked=tracked, anchor=np.asarray(anchor),
                        joints=joints, radii=np.full(hs.N_JOINTS, 0.01),
                        valid=np.ones(hs.N_JOINTS, bool))


def published(out) -> m.HandTarget:
    """The target as the bridge publishes it (services/headset_bridge/service.py)."""
    return m.HandTarget(stamp=0.0, grasp_pose=matrix_to_pose(out.grasp), twist=out.grasp_twist,
                        palm_pose=matrix_to_pose(out.palm), tracking=out.tracking,
                        object="box")


# --- the regressions ------------------------------------------------------------------------

@pytest.mark.parametrize("value", [3.4e38, 1e300, 1.7e308])
def test_a_hand_with_huge_finite_positions_is_refused_not_filtered(value):
    core = BridgeCore(CATALOG["cardboard_box"])
    held = core.on_frame(frame(0.0))
    with np.errstate(**NUMPY_RAISE):
        out = core.on_frame(frame(0.011, palm_unity=[value, value, -value, 0, 0, 0, 1]))
    assert out is None and core.refusals == 1
    assert "palm" in core.refused and "m from the headset's origin" in core.refused
    assert core.last is held


def test_a_time_gap_of_1e300_s_starts_the_filters_afresh():
    core = BridgeCore(CATALOG["cardboard_box"])
    core.on_frame(frame(0.0))
    with np.errstate(**NUMPY_RAISE):  # dt**4 raised OverflowError here
        out = core.on_frame(frame(1e300))
    assert out.tracking and np.array_equal(out.hand_velocity, np.zeros(3))


def test_a_palm_beyond_the_robots_workspace_is_refused():
    core = BridgeCore(CATALOG["cardboard_box"])
    far = make_pose(np.array([4.0, 3.5, 0.3]), PALM[:3, :3])
    assert core.on_frame(frame(0.0, far)) is None
    assert core.refused.startswith("palm 5.32 m from the robot base, more than 5 m")
    assert core.last is None


def test_a_palm_faster_than_a_hand_is_refused_and_the_target_stays():
    core = BridgeCore(CATALOG["cardboard_box"])
    held = core.on_frame(frame(0.0))
    jump = make_pose(PALM[:3, 3] + [0.0, 0.5, 0.0], PALM[:3, :3])
    assert core.on_frame(frame(0.011, jump)) is None
    assert "palm moved 0.5 m in 0.011 s, faster than 10 m/s" == core.refused
    assert core.last is held
    # Bunched frames (a repeated time stamp) may still move a little; the next good
    # frame is taken and clears the reason.
    nudge = make_pose(PALM[:3, 3] + [0.0, 0.05, 0.0], PALM[:3, :3])
    assert core.on_frame(frame(0.0, nudge)) is not None and core.refused is None
    assert core.refusals == 1


def test_refused_frames_alone_lose_tracking_and_the_hand_is_taken_anew():
    core = BridgeCore(CATALOG["cardboard_box"])
    core.on_frame(frame(0.0))
    moved = make_pose(PALM[:3, 3] + [0.0, 0.0, 3.0], PALM[:3, :3])
    t, lost = 0.0, None
    while lost is None:  # 3 m away within 0.3 s: faster than a hand
        t += 0.011
        assert core.on_frame(frame(t, moved)) is None and "faster than" in core.refused
        lost = core.check(t)
    assert not lost.tracking and t > PARAMS.lost_after_s
    back = core.on_frame(frame(t + 0.011, moved))
    assert back.tracking and np.allclose(back.palm, moved, atol=1e-6)
    assert np.array_equal(back.hand_velocity, np.zeros(3))


# --- the fuzzers ----------------------------------------------------------------------------

time_steps = (st.floats(1 / 120, 1 / 30) | st.sampled_from([0.0, -0.011, -5.0, 1e-300, 5e-324,
                                                            1e-9, 1.0, 1e6, 1e300])
              | st.floats(allow_nan=False, allow_infinity=False))
# Moves of the palm between frames (robot frame, m): tracking noise to light years.
jumps = st.sampled_from([0.0, 0.002, 0.02, 0.2, 2.0, 1e3, 1e300]) | st.floats(0.0, 10.0)


@st.composite
def anchors(draw) -> np.ndarray:
    kind = draw(st.sampled_from(["fixed", "fixed", "random", "far", "odd"]))
    if kind == "fixed":
        return ANCHOR
    if kind == "random":
        return np.concatenate([draw(st.lists(st.floats(-20, 20), min_size=3, max_size=3)),
                               draw(unit_quaternions())])
    if kind == "far":
        return np.array([draw(nasty_floats), 1.0, -2.0, 0.0, 0.0, 0.0, 1.0])
    return np.array([0.0, 0.0, 0.0, *draw(st.lists(nasty_floats, min_size=4, max_size=4))])


@st.composite
def frame_sequences(draw) -> list[tuple[hs.HandFrame, float, str, float | None]]:
    """Frames of one session, each with the bridge's receive time, the object held and
    maybe a check of tracking after it (bridge clock): the palm wanders by `jumps`
    (robot frame), its time by `time_steps`; some frames untracked, some with a palm
    quaternion or an anchor that is no rotation."""
    anchor = draw(anchors())
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    t = draw(st.sampled_from([0.0, 1e9, -1e300, 1e308]) | st.floats(-1e6, 1e6))
    p = np.array([0.5, 0.0, 0.3])
    now = 0.0
    out = []
    for _ in range(draw(st.integers(1, 12))):
        step = draw(time_steps)
        t = t + step if math.isfinite(t + step) else draw(st.floats(-1e6, 1e6))
        now += draw(st.sampled_from([0.011, 0.0, 0.3]))
        direction = rng.normal(size=3)
        p = p + draw(jumps) * direction / np.linalg.norm(direction)
        if not np.isfinite(p).all():
            p = np.array([0.5, 0.0, 0.3])
        rotation = quat_to_matrix(draw(unit_quaternions()))
        palm_unity = None
        if draw(st.integers(0, 9)) == 0:
            palm_unity = np.array([*p, *draw(st.lists(nasty_floats, min_size=4, max_size=4))])
        with np.errstate(over="ignore", invalid="ignore"):  # the test's own arithmetic
            try:
                f = frame(t, make_pose(p, rotation), anchor, draw(st.integers(0, 7)) > 0,
                          palm_unity)
            except (ValueError, np.linalg.LinAlgError):
                continue  # an anchor so odd that no headset pose of the palm exists
        check = draw(st.sampled_from([None, None, now, now + 2 * PARAMS.lost_after_s]))
        out.append((f, now, draw(st.sampled_from(sorted(CATALOG))), check))
    return out


@FRAMES
@given(frames=frame_sequences())
def test_extreme_frames_give_finite_targets_or_a_counted_refusal(frames):
    core = BridgeCore(CATALOG["cardboard_box"])
    taken: tuple[float, np.ndarray] | None = None
    refusals = 0
    with np.errstate(**NUMPY_RAISE):
        for f, now, name, check in frames:
            core.set_object(CATALOG[name])
            before = core.last
            out = core.on_frame(f, now)
            good = f.tracked and f.valid[hs.PALM]
            if not good:
                taken = None  # tracking lost: the hand may come back anywhere
                assert core.refused is None
                continue
            if out is None:  # refused: counted with its reason, the target unchanged
                refusals += 1
                assert isinstance(core.refused, str) and core.refused
                assert core.refusals == refusals and core.last is before
                continue
            assert core.refused is None and out.tracking
            for a in (out.palm, out.grasp, out.grasp_twist, out.hand_velocity):
                assert np.isfinite(a).all()
            published(out)
            # What was taken is a hand: within reach of the robot, no faster than a hand.
            palm = hs.relative_to_anchor(f.anchor, f.joints[hs.PALM])[:3, 3]
            assert np.linalg.norm(palm) <= PARAMS.max_palm_distance_m
            assert np.linalg.norm(out.palm[:3, 3]) <= PARAMS.max_palm_distance_m + 1e-9
            if taken is not None:
                step = max(f.t - taken[0], PARAMS.min_step_s)
                assert np.linalg.norm(palm - taken[1]) <= PARAMS.max_hand_speed * step + 1e-9
            taken = (f.t, palm)
            lost = None if check is None else core.check(check)
            if lost is not None:
                assert not lost.tracking and np.isfinite(lost.grasp).all()
                published(lost)
                taken = None


@FRAMES
@given(steps=st.lists(st.tuples(time_steps, nasty_floats, nasty_floats, nasty_floats),
                      min_size=1, max_size=15))
def test_the_filters_give_finite_estimates_or_refuse_the_measurement(steps):
    kalman, low_pass = HandVelocityKalman(), PoseLowPass()
    t = 0.0
    with np.errstate(**NUMPY_RAISE):
        for dt, x, y, z in steps:
            t = t + dt if math.isfinite(t + dt) else 0.0
            p = np.array([x, y, z])
            ok = bool(np.isfinite(p).all()) and math.hypot(x, y, z) <= MAX_POSITION_M
            try:
                v = kalman.update(t, p)
            except ValueError as exc:
                assert not ok and "position" in str(exc)
            else:
                assert ok and np.isfinite(v).all() and np.isfinite(kalman.P).all()
            try:
                pose = low_pass.update(t, make_pose(p, np.eye(3)))
            except ValueError as exc:
                assert not ok and "position" in str(exc)
            else:
                assert ok and np.isfinite(pose).all()
