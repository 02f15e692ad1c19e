"""The recorder's core on its own, writing a real .rrd read back with Rerun's reader: one
row per tick even when the robot asks again at start-up, and gaps counted."""

from __future__ import annotations

import numpy as np
import rerun as rr

from handover.view import summarize
from services.recorder import layout as L
from services.recorder.core import SessionRecorder
from services.recorder.draw import Scale
from shared import components as table
from shared import messages as m
from shared.catalog import load_catalog

SCALE = Scale(spring_force_max=70.0, activate_speed=0.1, activate_distance=0.15,
              close_distance=0.02, repulsor_sigmas=(0.1,))


def state(seq: int, tau_ext: np.ndarray | None = None) -> m.JointState:
    tau_ext = np.zeros(7) if tau_ext is None else tau_ext
    return m.JointState(stamp=seq * 0.001, seq=seq, q=np.zeros(7), dq=np.zeros(7),
                        tau=np.zeros(7), tau_ext=tau_ext, gripper_width=0.08,
                        robot_adds_gravity=False, holding=False)


def command(seq: int) -> m.TorqueCommand:
    return m.TorqueCommand(stamp=seq * 0.001, seq=seq, tau=np.full(7, 0.5))


def test_a_repeated_state_and_its_repeated_answer_give_one_row_and_a_gap_is_counted(tmp_path):
    out = tmp_path / "r.rrd"
    rec = rr.RecordingStream("recorder-core-test")
    rec.save(str(out))
    core = SessionRecorder(rec, "lockstep", SCALE, load_catalog(), scene_hz=0.0)
    core.log_static()
    # Start-up: the robot repeats state 0 until the controller answers, which it does
    # each time with the same command; then ticks 1, 2 and (one lost) 4.
    for seq in (0, 0, 0, 1, 2, 4):
        core.record("joint_state", state(seq), 0.0)
        core.record("torque_command", command(seq), 0.0)
    core.flush()
    rec.flush()
    rec.disconnect()
    assert core.repeats == {"joint_state": 2, "torque_command": 2}
    assert core.gaps == {"joint_state": 1, "torque_command": 1}
    rows = summarize(out)
    assert rows[f"{L.ROBOT_JOINTS}/panda_joint1"] == 4
    assert rows[L.TORQUE_RATIO] == 4


def test_an_fr3_session_is_drawn_with_the_fr3s_urdf_and_a_model_mismatch_is_noted(tmp_path):
    from shared.robot import FR3

    out = tmp_path / "fr3.rrd"
    rec = rr.RecordingStream("recorder-core-fr3")
    rec.save(str(out))
    core = SessionRecorder(rec, "realtime", SCALE, load_catalog(), FR3, scene_hz=0.0)
    core.log_static()
    for seq in range(3):
        core.record("joint_state", state(seq), 0.0)
    core.record("robot_info", m.RobotInfo(stamp=1.0, model="panda", driver="simbot",
                                          mode="running"), 0.0)
    core.record("robot_info", m.RobotInfo(stamp=2.0, model="panda", driver="simbot",
                                          mode="running"), 0.0)
    core.flush()
    rec.flush()
    rec.disconnect()
    rows = summarize(out)
    # The joint transforms come from the FR3's own URDF joints (fr3_joint1 ...).
    assert rows[f"{L.ROBOT_JOINTS}/fr3_joint1"] == 3
    assert f"{L.ROBOT_JOINTS}/panda_joint1" not in rows
    assert rows[L.RECORDER_LOG] == 1  # the mismatch, noted once


def test_each_hand_of_a_real_headset_is_drawn_as_its_own_skeleton(tmp_path):
    out = tmp_path / "r.rrd"
    rec = rr.RecordingStream("recorder-core-hands")
    rec.save(str(out))
    core = SessionRecorder(rec, "realtime", SCALE, load_catalog(), scene_hz=0.0)
    core.log_static()
    joints = np.tile([0.5, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0], (26, 1))
    for k, hand in enumerate(["right", "left", "right"]):
        core.record("hand_skeleton", m.HandSkeleton(
            stamp=1.0 + k * 0.01, joints=joints, valid=np.ones(26), radii=np.full(26, 0.01),
            tracking=True, hand=hand), 0.0)
    core.flush()
    rec.flush()
    rec.disconnect()
    rows = summarize(out)
    assert rows[L.SKELETON_JOINTS] == 2 and rows[L.LEFT_SKELETON_JOINTS] == 1


def test_the_hand_spheres_are_drawn_at_their_joints_and_not_while_away(tmp_path):
    """The palm's sphere and the hand's, each with its own radius; a hand sphere whose
    joint the headset did not give sits far away and is left out of the picture."""
    import rerun.chunk as rc

    out = tmp_path / "r.rrd"
    rec = rr.RecordingStream("recorder-core-hand-spheres")
    rec.save(str(out))
    scale = Scale(spring_force_max=70.0, activate_speed=0.1, activate_distance=0.15,
                  close_distance=0.02, repulsor_sigmas=(0.1, 0.03, 0.03))
    core = SessionRecorder(rec, "realtime", scale, load_catalog(), scene_hz=0.0)
    core.log_static()
    palm_sphere, tip = [0.5, 0.0, 0.2], [0.55, 0.05, 0.31]
    for k, centres in enumerate([[palm_sphere, tip, [1e3] * 3], [palm_sphere] + [[1e3] * 3] * 2]):
        layout = table.tick_layout(n_rep=3)
        values = table.buffer(layout, repulsor_centres=centres)
        core.record("diagnostics", table.diagnostics(
            layout, values, stamp=1.0 + 0.01 * k, seq=10 * k, tau=np.zeros(7), alpha=0.1,
            compute_us=1.0, tracking=True, clipped=False), 0.0)
    core.flush()
    rec.flush()
    rec.disconnect()
    drawn = []
    for chunk in rc.RrdReader(out).stream():
        if chunk.entity_path == L.REPULSORS and not chunk.is_static:
            batch = chunk.to_record_batch()
            drawn += list(zip(batch.column("Ellipsoids3D:centers").to_pylist(),
                              batch.column("Ellipsoids3D:half_sizes").to_pylist(), strict=True))
    assert len(drawn) == 2
    (centres0, sizes0), (centres1, sizes1) = drawn
    assert np.allclose(centres0, [palm_sphere, tip]) and np.allclose(centres1, [palm_sphere])
    assert np.allclose(np.array(sizes0)[:, 0], [0.1, 0.03]) and np.allclose(sizes1, 0.1)


def test_the_external_torque_is_plotted_at_the_scene_rate_against_the_pressing_threshold(
        tmp_path):
    """What tells a finger on top from springs at rest (the gripper module's
    contact_torque) is in the recording: the robot's external torque per joint, at the
    scene's rate, beside the threshold, while the applied torque keeps every tick."""
    import dataclasses

    import rerun.chunk as rc

    out = tmp_path / "ext.rrd"
    rec = rr.RecordingStream("recorder-core-external-torque")
    rec.save(str(out))
    core = SessionRecorder(rec, "lockstep", dataclasses.replace(SCALE, contact_torque=3.0),
                           load_catalog(), scene_hz=30.0)
    core.log_static()
    pressed = np.array([0.0, 14.0, -2.0, 0.0, 0.0, 0.0, 0.5])  # a finger on the box's top
    for seq in range(1000):  # one second of 1 kHz states
        core.record("joint_state", state(seq, pressed * seq / 1000), 0.0)
    core.flush(final=True)
    rec.flush()
    rec.disconnect()
    rows = summarize(out)
    assert rows[L.TORQUE_APPLIED] == 1000 and 29 <= rows[L.TORQUE_EXTERNAL] <= 31
    series = {L.TORQUE_EXTERNAL: [], L.CONTACT_TORQUE: []}
    for chunk in rc.RrdReader(out).stream():
        if chunk.entity_path in series and not chunk.is_static:
            series[chunk.entity_path] += chunk.to_record_batch().column(
                "Scalars:scalars").to_pylist()
    assert np.allclose(series[L.TORQUE_EXTERNAL][-1], pressed * 0.967, atol=0.02)
    assert np.allclose(series[L.CONTACT_TORQUE], [[3.0, -3.0]])


def test_every_topic_of_the_table_is_drawn_or_knowingly_not(tmp_path):
    """The recorder routes by shared.topics.TOPICS; a topic it has no view of is counted
    as ignored (services/recorder/service.py), never a crash. Today it draws all."""
    from shared.topics import TOPICS

    rec = rr.RecordingStream("recorder-core-topics")
    rec.save(str(tmp_path / "t.rrd"))
    core = SessionRecorder(rec, "lockstep", SCALE, load_catalog(), scene_hz=0.0)
    drawn = {t.name for t in TOPICS if core.draws(t.name)}
    rec.disconnect()
    assert drawn == {t.name for t in TOPICS}
    assert not core.draws("a_topic_added_without_a_view")


def test_the_persons_true_palm_is_drawn_beside_the_measured_one(tmp_path):
    """simbot following another simulator says where the palm truly is: drawn at its own
    path, one row per message, so the headset's error shows against L.PALM."""
    out = tmp_path / "person.rrd"
    rec = rr.RecordingStream("recorder-core-person")
    rec.save(str(out))
    core = SessionRecorder(rec, "realtime", SCALE, load_catalog(), scene_hz=0.0)
    core.log_static()
    for k in range(5):
        core.record("person_hand", m.PersonHand(
            stamp=0.001 * k, palm_pose=np.array([0.5, 0.01 * k, 0.3, 0.0, 0.0, 0.0, 1.0]),
            held=k < 3), 0.0)
    core.flush()
    rec.flush()
    rec.disconnect()
    assert summarize(out)[L.PERSON_PALM] == 5


def test_a_generated_grasps_candidates_are_drawn_and_go_with_their_object(tmp_path):
    """The mug's grasp is generated: the recording shows the candidates considered
    (arrows along their approach, the chosen labelled) in the palm's frame, drawn again
    when the bridge chooses another; the box's grasp is written, so handing over the box
    next clears them."""
    import rerun.chunk as rc

    from shared.generated_grasps import considered

    out = tmp_path / "candidates.rrd"
    rec = rr.RecordingStream("recorder-core-candidates")
    rec.save(str(out))
    catalog = load_catalog()
    core = SessionRecorder(rec, "lockstep", SCALE, catalog, scene_hz=0.0)
    core.log_static()
    pose = np.array([0.5, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0])
    for t, name, choice in ((0.1, "mug", 0), (0.15, "mug", 0), (0.16, "mug", 3),
                            (0.2, "cardboard_box", 0)):
        core.record("hand_target", m.HandTarget(stamp=t, grasp_pose=pose, twist=np.zeros(6),
                                                palm_pose=pose, tracking=True,
                                                object=name, grasp_choice=choice), t)
    core.flush(final=True)
    rec.flush()
    rec.disconnect()
    logged = [chunk.to_record_batch() for chunk in rc.RrdReader(out).stream()
              if chunk.entity_path == L.GRASP_CANDIDATES]
    vectors = [v for b in logged if "Arrows3D:vectors" in b.schema.names
               for v in b.column("Arrows3D:vectors").to_pylist() if v]
    labels = [v for b in logged if "Arrows3D:labels" in b.schema.names
              for v in b.column("Arrows3D:labels").to_pylist() if v]
    expected = considered(catalog["mug"])
    assert len(vectors) == 2 and len(vectors[0]) == len(expected) >= 4  # chosen again once
    mug_in_palm = catalog["mug"].in_palm.matrix()
    chosen = mug_in_palm[:3, :3] @ catalog["mug"].grasp.matrix()[:3, 2]
    assert np.allclose(np.array(vectors[0][0]) / 0.04, chosen, atol=1e-5)
    assert [labels[0].index("chosen"), labels[1].index("chosen")] == [0, 3]
    assert any("clear" in n.lower() for b in logged for n in b.schema.names), \
        [b.schema.names for b in logged]
