"""Choosing a generated grasp again as the person turns the object (issue 27): the bridge
re-scores the object's kept candidates for each pose, keeps its choice against small
differences and flicker, and the target carries the chosen grasp's width and depth to
the gripper module."""

from __future__ import annotations

import math

import numpy as np
import pytest

from handover.bench.plan import PALM_START
from services.gripper.observation import ObjectGrasp, observe
from services.headset_bridge.core import BridgeCore, BridgeParams, GraspChooser, hand_target
from shared import headset as hs
from shared.catalog import load_catalog
from shared.generated_grasps import choices
from shared.geometry import axis_angle_to_matrix, make_pose, pose_to_matrix
from shared.grasp_candidates import GraspChoices, diverse, generate, wrist_scores
from shared.shapes import Shape

ANCHOR = hs.matrix_to_unity_pose(np.eye(4))


def frame(t: float, palm: np.ndarray) -> hs.HandFrame:
    joints = np.zeros((hs.N_JOINTS, 7))
    joints[:, 6] = 1.0
    joints[hs.PALM] = hs.robot_to_headset(ANCHOR, palm)
    return hs.HandFrame(seq=0, t=t, hand="right", tracked=True, anchor=ANCHOR, joints=joints,
                        radii=np.full(hs.N_JOINTS, 0.01), valid=np.ones(hs.N_JOINTS, bool))


def turned(palm: np.ndarray, axis, degrees: float) -> np.ndarray:
    """`palm` turned about `axis` (base frame) through its centre."""
    return make_pose(palm[:3, 3], axis_angle_to_matrix(axis, math.radians(degrees))
                     @ palm[:3, :3])


@pytest.fixture(scope="module")
def mug():
    obj = load_catalog()["mug"]
    assert obj.grasp_source == "generated"
    return obj


def hold(core: BridgeCore, palm: np.ndarray, t0: float, seconds: float = 1.0):
    """Frames at 100 Hz with the palm at `palm` (the low-pass settles on it)."""
    out = None
    for k in range(int(seconds * 100)):
        out = core.on_frame(frame(t0 + 0.01 * k, palm))
    return out


def test_a_turned_mug_is_grasped_again_where_the_wrist_turns_least(mug):
    core = BridgeCore(mug)
    first = hold(core, PALM_START, 0.0)
    assert first.grasp_choice == 0  # as offered: the catalog's grasp
    assert np.allclose(first.grasp, PALM_START @ mug.grasp_in_palm(), atol=1e-3)
    palm = turned(PALM_START, [0, 0, 1], 90.0)
    out = hold(core, palm, 1.0)
    kept = core.chooser.choices
    assert out.grasp_choice != 0 and core.chooser.changes == 1
    # The chosen one scores more than the first for the mug turned (it beat the one
    # held by the margin on the way) and turns the wrist less.
    object_in_base = out.palm @ mug.in_palm.matrix()
    rotations = np.einsum("ij,njk->nik", object_in_base[:3, :3], kept.poses[:, :3, :3])
    wrist = wrist_scores(rotations, kept.robot_tcp)
    scores = kept.scores(object_in_base)
    assert scores[out.grasp_choice] > scores[0] + 0.5 * BridgeParams().choice_margin
    assert wrist[out.grasp_choice] > wrist[0]
    # The target is that candidate on the palm, with its width and depth.
    grasp = out.palm @ mug.in_palm.matrix() @ kept.poses[out.grasp_choice]
    assert np.allclose(out.grasp, grasp, atol=1e-9)
    msg = hand_target(out, 2.0, "mug")
    assert msg.grasp_choice == out.grasp_choice
    assert msg.grasp_width == pytest.approx(kept.widths[out.grasp_choice])
    assert msg.grasp_depth == pytest.approx(kept.depths[out.grasp_choice])
    assert np.allclose(pose_to_matrix(msg.grasp_pose), grasp, atol=1e-6)


def test_a_small_turn_keeps_the_grasp_the_arm_heads_for(mug):
    core = BridgeCore(mug)
    hold(core, PALM_START, 0.0)
    for k, axis in enumerate(([0, 0, 1], [1, 0, 0], [0, 1, 0])):
        out = hold(core, turned(PALM_START, axis, 20.0), 1.0 + k)
        assert out.grasp_choice == 0
    assert core.chooser.changes == 0


def test_a_written_grasp_is_never_chosen_again():
    box = load_catalog()["cardboard_box"]
    core = BridgeCore(box)
    hold(core, PALM_START, 0.0)
    out = hold(core, turned(PALM_START, [0, 0, 1], 120.0), 1.0)
    assert core.chooser is None and out.grasp_choice == 0
    assert np.allclose(out.grasp, out.palm @ box.grasp_in_palm())
    assert out.grasp_width == box.grasp_width and out.grasp_depth == 0.0


def two_grasps(robot_tcp: np.ndarray) -> GraspChoices:
    """Two grasps of one object: the robot's start orientation, and a quarter turn off it
    about the approach; the second 4 cm wide, the first 3."""
    quarter = axis_angle_to_matrix([0, 0, 1], math.pi / 2)
    poses = np.stack([make_pose(np.zeros(3), robot_tcp),
                      make_pose(np.zeros(3), robot_tcp @ quarter)])
    return GraspChoices(poses, np.array([0.03, 0.04]), np.array([0.01, 0.02]),
                        np.zeros(2), np.zeros(2), 0.1, robot_tcp)


def test_the_choice_follows_the_turn_and_never_flickers():
    tcp = axis_angle_to_matrix([1, 0, 0], math.pi)  # pointing down, as the Panda starts
    chooser = GraspChooser(np.eye(4), two_grasps(tcp), margin=0.02, dwell_s=0.3)
    quarter = make_pose(np.zeros(3), axis_angle_to_matrix([0, 0, 1], -math.pi / 2))
    assert chooser.choose(0.0, np.eye(4)).choice == 0
    turned_by_quarter = chooser.choose(0.01, quarter)
    assert turned_by_quarter.choice == 0  # within the dwell of the first choice
    held = chooser.choose(0.31, quarter)
    assert held.choice == 1 and held.width == 0.04 and held.depth == 0.02
    # A hand that turns back and forth every frame: at most a change per dwell.
    for k in range(200):
        chooser.choose(0.32 + 0.01 * k, quarter if k % 2 else np.eye(4))
    assert chooser.changes <= 1 + math.ceil(2.0 / 0.3)
    # Both equally good: the one held stays (the margin).
    half_way = make_pose(np.zeros(3), axis_angle_to_matrix([0, 0, 1], -math.pi / 4))
    before = chooser.choose(10.0, half_way).choice
    assert chooser.choose(11.0, half_way).choice == before


def test_the_wrist_score_is_the_turn_counting_the_fingers_half_turn_as_none():
    rng = np.random.default_rng(3)
    base = axis_angle_to_matrix(rng.normal(size=3), 1.0)
    flip = np.diag([-1.0, -1.0, 1.0])
    for _ in range(50):
        r = axis_angle_to_matrix(rng.normal(size=3), rng.uniform(0, math.pi))
        angles = [math.acos(np.clip((np.trace(base.T @ r @ f) - 1) / 2, -1, 1))
                  for f in (np.eye(3), flip)]
        assert wrist_scores(r[None], base)[0] == pytest.approx(1 - min(angles) / math.pi)
    assert wrist_scores((base @ flip)[None], base)[0] == pytest.approx(1.0)


def test_the_kept_candidates_differ_from_each_other(mug):
    surface = Shape("cylinder", (0.03, 0.06)).surface()
    found = generate(surface, np.zeros((0, 3)), 0.01, np.array([0.0, 0.0, -1.0]))
    kept = diverse(found, 24)
    assert kept[0] is found[0] and 1 < len(kept) <= 24
    cos = math.cos(math.radians(20.0))
    for i, a in enumerate(kept):
        for b in kept[:i]:
            alike = a.pose[:3, 2] @ b.pose[:3, 2] > cos \
                and abs(a.pose[:3, 1] @ b.pose[:3, 1]) > cos \
                and np.linalg.norm(a.pose[:3, 3] - b.pose[:3, 3]) < 0.015
            assert not alike
    kept_mug = choices(mug)
    assert len(kept_mug.poses) > 1 and np.allclose(kept_mug.poses[0], mug.grasp.matrix(),
                                                   atol=1e-6)


def test_the_gripper_module_closes_on_the_targets_grasp_not_the_catalogs():
    target = hand_target(None, 0.0, "mug")
    objects = {"mug": ObjectGrasp(0.004, 0.026)}
    assert observe(0.0, 0.08, hand_target=target, objects=objects).object_width == 0.004
    chosen = target.replace(grasp_width=0.05, grasp_depth=0.01, grasp_choice=2)
    seen = observe(0.0, 0.08, hand_target=chosen, objects=objects)
    assert seen.object_width == 0.05 and seen.object_depth == 0.01
