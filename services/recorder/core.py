"""The session recorder without any transport: decoded messages in, Rerun columns out.

Each message becomes rows of its entities (services.recorder.rows: buffers sent as
columns at each flush, the 3D scene at a viewer's rate, series that hold their value as
exact steps); this module says what each message draws: the robot from its URDF, the
hand, the object, the VMC points, springs and spheres, the plots every component
declares, the event log, the counters.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Callable

import numpy as np
import rerun as rr

from services.recorder import layout as L
from services.recorder.draw import (
    Scale,
    failure_marker,
    ghost_gripper,
    grasp_candidates,
    joint_builder,
    norm_columns,
    object_box,
    pair_points_look,
    points_columns,
    scalar_columns,
    skeleton_bones,
    skeleton_bones_look,
    skeleton_points,
    skeleton_points_look,
    spheres_columns,
    spheres_look,
    springs_columns,
    springs_look,
    total_norm_columns,
    transform_columns,
)
from services.recorder.rows import SCENE_HZ, WALL_TIME, Rows
from services.recorder.segments import Verdict
from shared import components as table
from shared import messages as m
from shared.catalog import CatalogObject
from shared.params import ControllerParams
from shared.robot import PANDA, RobotModel, panda_description_dir

_PHASES = {p: i for i, p in enumerate(m.GRIPPER_PHASES)}
_SEVERITY = {"info": rr.TextLogLevel.INFO, "warning": rr.TextLogLevel.WARN,
             "error": rr.TextLogLevel.ERROR}
_PLOTS = "/plots/"  # where a component's declared plots land
THRESHOLDS_EVERY_S = 5.0
FAR_AWAY_M = 100.0  # a sphere centre farther from the robot base is no place in the cell
# Health counters that mean a message was refused or lost.
BAD_COUNTERS = ("rejected", "dropped", "overrun", "invalid", "missing", "ignored")


class SessionRecorder:
    """Turns every handover message into rows of the recording `rec`."""

    def __init__(self, rec: rr.RecordingStream, timing: str, scale: Scale,
                 catalog: dict[str, CatalogObject], robot: RobotModel = PANDA,
                 components: type = ControllerParams, scene_hz: float = SCENE_HZ,
                 wall_origin: float | None = None) -> None:
        self.robot = robot
        self.wall_origin = wall_origin
        self.out = Rows(timing, scene_hz, wall_origin)  # (services.recorder.rows)
        # How the current handover ended, once it has (take_verdict); a cell with a judge
        # (HandoverOutcome) is `judged`, one without ends a handover when the module lets
        # go of what it grasped.
        self._verdict: Verdict | None = None
        self.judged = False
        self._urdf = None
        self._thresholds_at = -math.inf  # the stamp the threshold lines last reached
        # The controller's parameter class: how its diagnostics are laid out and plotted.
        self.components = components
        self._plotted = table.plotted(components)
        self._model_noted = False
        if timing not in ("lockstep", "realtime"):
            raise ValueError(f"timing {timing!r}: lockstep or realtime")
        self.rec, self.timing, self.scale, self.catalog = rec, timing, scale, catalog
        self.timeline = self.out.timeline
        self.rows = self.out.sent  # rows sent per entity, for reports and tests
        self.messages: Counter[str] = Counter()  # messages recorded per topic name
        self.last_stamp = 0.0
        self._object: str | None = None
        self._candidates_shown = False  # a generated grasp's candidates are drawn
        self._chosen = 0  # which of them the bridge chose
        self._last_phase: str | None = None
        self._last_pairs = None
        self._handlers: dict[str, Callable] = {}
        self._last_seq: dict[str, int] = {}
        self.gaps: Counter[str] = Counter()
        self.repeats: Counter[str] = Counter()
        self._arm_rows: list[tuple] = []
        self._finger_rows: list[tuple] = []

    # --- static content ------------------------------------------------------------------

    def urdf(self):
        """The robot's URDF tree (loaded once)."""
        if self._urdf is None:
            # The Panda's URDF names its meshes package://example-robot-data/...: tell
            # Rerun's URDF loader where that package lives (the FR3's are relative to its file).
            os.environ.setdefault("ROS_PACKAGE_PATH", str(panda_description_dir().parents[2]))
            self._urdf = rr.urdf.UrdfTree.from_file_path(str(self.robot.urdf_path()))
        return self._urdf

    def log_model(self, rec: rr.RecordingStream) -> None:
        """The robot's meshes (from its URDF; about 8 MB for the Panda) into `rec`."""
        self.urdf().log_urdf_to_recording(rec)

    def log_static(self, model: bool = True) -> None:
        """The robot model (unless `model` is false: segments share one model file), the
        frame that ties it to /world, series names and the ghost."""
        urdf = self.urdf()
        if model:
            self.log_model(self.rec)
        columns = {name: joint_builder(urdf.get_joint_by_name(name))
                   for name in self._joint_names()}
        self._arm_rows = [(f"{L.ROBOT_JOINTS}/{name}", columns[name], i)
                          for i, name in enumerate(self.robot.arm_joint_names)]
        self._finger_rows = [(f"{L.ROBOT_JOINTS}/{name}", columns[name])
                             for name in self.robot.finger_joint_names]
        self.rec.log("/robot/base", rr.Transform3D(parent_frame="tf#/world",
                                                   child_frame=self.robot.base_link),
                     static=True)
        lines = {L.PAIR_DISTANCES: L.PAIR_NAMES, L.TORQUE_RATIO: L.JOINT_SERIES,
                 L.TORQUE_APPLIED: L.JOINT_SERIES, L.TORQUE_EXTERNAL: L.JOINT_SERIES,
                 L.TORQUE_LIMIT: ["+limit", "-limit"], L.CONTACT_TORQUE: ["+pressing", "-pressing"]}
        lines |= {_PLOTS + p.plot: list(p.series) for p in self._plotted if p.series}
        for path, names in lines.items():
            self.rec.log(path, rr.SeriesLines(names=names), static=True)
        for path, name in L.SERIES_NAMES.items():
            self.rec.log(path, rr.SeriesLines(names=name), static=True)
        self.rec.log(L.PREVIEW_GHOST, rr.LineStrips3D(ghost_gripper(), colors=[120, 200, 255],
                                                       radii=0.002), static=True)
        for path, look in ((L.GRIPPER_POINTS, pair_points_look()),
                           (L.TARGET_POINTS, pair_points_look()), (L.SPRINGS, springs_look()),
                           (L.REPULSORS, spheres_look()),
                           (L.SKELETON_JOINTS, skeleton_points_look()),
                           (L.LEFT_SKELETON_JOINTS, skeleton_points_look()),
                           (L.SKELETON_BONES, skeleton_bones_look()),
                           (L.LEFT_SKELETON_BONES, skeleton_bones_look())):
            self.rec.log(path, look, static=True)
        self.rec.log(L.GRASP_TARGET, rr.TransformAxes3D(0.05), static=True)
        self.rec.log(L.PALM, rr.TransformAxes3D(0.04), static=True)

    # --- messages ------------------------------------------------------------------------

    def record(self, kind: str, msg: m.Message, received: float, service: str = "") -> None:
        """One decoded message of topic `kind` (a topics.MESSAGE_TYPES name, or "event" /
        "health" with the sending service), received at wall time `received`."""
        handler = self._handlers.get(kind)
        if handler is None:
            handler = self._handlers[kind] = getattr(self, f"_on_{kind}", None)
            if handler is None:
                raise ValueError(f"no recording for topic kind {kind!r}")
        self.messages[kind] += 1
        if kind in ("event", "health"):
            handler(msg, received, service)
        else:
            handler(msg, received)

    def draws(self, kind: str) -> bool:
        """Whether the recording has a view of topic `kind` (an `_on_<kind>` method)."""
        return hasattr(self, f"_on_{kind}")

    def note(self, text: str, level: str = rr.TextLogLevel.WARN) -> None:
        """A recorder's own remark (an invalid message, a gap), at the latest stamp seen."""
        self._set_time(self.last_stamp, None)
        self.rec.log(L.RECORDER_LOG, rr.TextLog(text, level=level))

    def _stamp(self, stamp: float) -> float:
        self.last_stamp = max(self.last_stamp, stamp)
        return stamp

    def _fresh(self, kind: str, seq: int, every_tick: bool = True) -> bool:
        """Note gaps in `seq` (for streams sent `every_tick`); False for a repeat of the
        last message (the robot asking again at start-up, and the controller's same
        answer), kept out of the series so that each tick has one row."""
        last = self._last_seq.get(kind)
        if seq == last:
            self.repeats[kind] += 1
            return False
        if every_tick and last is not None and seq > last + 1:
            self.gaps[kind] += seq - last - 1
            self.note(f"{kind}: {seq - last - 1} message(s) missing before seq {seq}")
        self._last_seq[kind] = seq
        return True

    def _joint_names(self) -> tuple[str, ...]:
        return self.robot.arm_joint_names + self.robot.finger_joint_names

    def _on_joint_state(self, s: m.JointState, received: float) -> None:
        t = self._stamp(s.stamp)
        if not self._fresh("joint_state", s.seq):
            return
        if self.out.scene_due(L.ROBOT_JOINTS, t):  # the joints move together
            q = s.q.tolist()
            for path, build, i in self._arm_rows:
                self.out.append(path, build, t, received, q[i])
            for path, build in self._finger_rows:
                self.out.append(path, build, t, received, 0.5 * s.gripper_width)
        self.out.scalars(L.TORQUE_APPLIED, t, received, s.tau)
        # At the scene's rate: a press is judged over 0.25 s, and at 1 kHz these seven
        # would add 0.07 MB/s to a recording (docs/performance.md).
        if s.tau_ext is not None and self.out.scene_due(L.TORQUE_EXTERNAL, t):
            self.out.scalars(L.TORQUE_EXTERNAL, t, received, s.tau_ext)

    def _on_torque_command(self, c: m.TorqueCommand, received: float) -> None:
        t = self._stamp(c.stamp)
        if not self._fresh("torque_command", c.seq):
            return
        self.out.scalars(L.TORQUE_RATIO, t, received, c.tau / self.robot.limits.tau_max)

    def _on_control_status(self, c: m.ControlStatus, received: float) -> None:
        """The controller's every-tick status: what the gripper module decides on."""
        t = self._stamp(c.stamp)
        if not self._fresh("control_status", c.seq):
            return
        self.out.scalars(L.PAIR_DISTANCES, t, received, c.pair_distances)
        self._last_pairs = c.pair_distances  # (a failure's marker is drawn at their largest)
        self.out.steps(L.ALPHA_USED, t, received, [c.alpha])
        self.out.scalars(L.TICK_LATENCY, t, received, [c.compute_us])
        self.out.steps(L.CLIPPED, t, received, [float(c.clipped)])
        self.out.add(L.GRIPPER_POINTS, points_columns, t, received, c.gripper_points)
        self.out.add(L.TARGET_POINTS, points_columns, t, received, c.target_points)

    def _on_diagnostics(self, d: m.ControllerDiagnostics, received: float) -> None:
        """The controller's full diagnostics, every few ticks: every component's plotted
        parts (as the components declare them), the springs and the spheres."""
        layout = table.diagnostics_layout(d, self.components)  # MessageError: not ours
        t = self._stamp(d.stamp)
        # Diagnostics come every few ticks (--diagnostics-every): no gaps to count.
        if not self._fresh("diagnostics", d.seq, every_tick=False):
            return
        v = d.values
        for part in self._plotted:  # norms are taken at flush time, over all rows at once
            value = np.atleast_1d(layout.view(v, part.name))
            self.out.steps(_PLOTS + part.plot, t, received, value,
                        norm_columns if part.reduce == "norm" else scalar_columns)
        self.out.steps(L.REPULSOR_FORCE, t, received, layout.view(v, "repulsor_forces"),
                    total_norm_columns)
        gripper = layout.view(v, "gripper_points")
        self.out.add(L.SPRINGS, self._springs_columns, t, received,
                  (gripper, layout.view(v, "target_points") - gripper,
                   layout.view(v, "spring_main") + layout.view(v, "spring_snap")))
        centres = layout.view(v, "repulsor_centres")
        if len(centres):
            sigmas = np.array(self.scale.repulsor_sigmas[:len(centres)])
            # A hand sphere without its joint sits far away (it pushes nothing): not drawn.
            here = np.linalg.norm(centres, axis=1) < FAR_AWAY_M
            if len(sigmas) == len(here):
                self.out.add(L.REPULSORS, spheres_columns, t, received,
                          (centres[here], sigmas[here]))

    def _on_hand_target(self, h: m.HandTarget, received: float) -> None:
        t = self._stamp(h.stamp)
        self.out.add(L.GRASP_TARGET, transform_columns, t, received, h.grasp_pose)
        self.out.add(L.PALM, transform_columns, t, received, h.palm_pose)
        self.out.steps(L.HAND_SPEED_BRIDGE, t, received, [math.hypot(*h.twist[:3].tolist())])
        if h.object and h.object != self._object:
            self._show_object(h.object, t, h.grasp_choice)
        elif self._candidates_shown and h.grasp_choice != self._chosen:
            self._set_time(t, None)
            self._show_candidates(self.catalog[self._object], h.grasp_choice)

    def _show_object(self, name: str, t: float, chosen: int = 0) -> None:
        self._object = name
        self._set_time(t, None)
        obj = self.catalog.get(name)
        if obj is None:
            self.note(f"hand target names {name!r}, which is not in the catalog")
            return
        self.rec.log(L.OBJECT, object_box(obj))
        if obj.grasp_source == "generated":
            self._show_candidates(obj, chosen)
        elif self._candidates_shown:  # the last object's are not this one's
            self.rec.log(L.GRASP_CANDIDATES, rr.Clear(recursive=False))
            self._candidates_shown = False

    def _show_candidates(self, obj, chosen: int) -> None:
        """The object's kept candidates, the one the bridge chose (grasp_choice) green."""
        from shared.generated_grasps import considered  # the generator: only if used

        kept = considered(obj)
        if chosen >= len(kept):
            self.note(f"hand target chose candidate {chosen} of {obj.name}, which has "
                      f"{len(kept)}")
            chosen = 0
        self.rec.log(L.GRASP_CANDIDATES, grasp_candidates(obj, kept, chosen))
        self._candidates_shown, self._chosen = True, chosen

    def _on_hand_skeleton(self, s: m.HandSkeleton, received: float) -> None:
        t = self._stamp(s.stamp)
        joints, bones = (L.LEFT_SKELETON_JOINTS, L.LEFT_SKELETON_BONES) if s.hand == "left" \
            else (L.SKELETON_JOINTS, L.SKELETON_BONES)
        self.out.add(joints, skeleton_points, t, received, (s.joints[:, :3], s.valid))
        self.out.add(bones, skeleton_bones, t, received, (s.joints[:, :3], s.valid))

    def _on_alpha(self, a: m.Alpha, received: float) -> None:
        t = self._stamp(a.stamp)
        self.out.steps(L.ALPHA_COMMANDED, t, received, [a.alpha])
        self.out.steps(L.SHIFT_COMMANDED, t, received, [a.shift])
        self.out.steps(L.ACROSS_COMMANDED, t, received, [a.shift_x])
        self.out.steps(L.DEEPER_COMMANDED, t, received, [a.deeper])

    def _on_gripper_module_state(self, g: m.GripperModuleState, received: float) -> None:
        t = self._stamp(g.stamp)
        self.out.steps(L.MODULE_PHASE, t, received, [float(_PHASES[g.phase])])
        if g.hand_tracked:
            self.out.steps(L.HAND_SPEED_MODULE, t, received, [g.hand_speed])
        if g.phase != self._last_phase:
            if self._last_phase == "grasped" and not self.judged:  # a real cell's handover
                self._verdict = Verdict("grasped", self._object or "")
            self._last_phase = g.phase
            self._set_time(t, received)
            self.rec.log(L.TRANSITIONS, rr.TextLog(f"-> {g.phase}: {g.reason}",
                                                   level=rr.TextLogLevel.INFO))

    def _on_grasp_preview(self, p: m.GraspPreview, received: float) -> None:
        self.out.add(L.PREVIEW, transform_columns, self._stamp(p.stamp), received, p.grasp_pose)

    def _on_gripper_state(self, g: m.GripperState, received: float) -> None:
        self.out.steps(L.GRIPPER_WIDTH, self._stamp(g.stamp), received, [g.width])

    def _on_gripper_command(self, c: m.GripperCommand, received: float) -> None:
        self._set_time(self._stamp(c.stamp), received)
        self.rec.log(L.COMMANDS, rr.TextLog(
            f"#{c.seq} {c.action} width {c.width * 100:.1f} cm, speed {c.speed:.2f} m/s, "
            f"force {c.force:.0f} N", level=rr.TextLogLevel.INFO))

    def _on_robot_info(self, r: m.RobotInfo, received: float) -> None:
        """Once per model: a recording drawn with another arm's URDF would mislead."""
        if r.model != self.robot.name and not self._model_noted:
            self._model_noted = True
            self.note(f"the robot is a {r.model} ({r.driver}), this recording draws a "
                      f"{self.robot.name}: start the recorder with --robot {r.model}")

    def _on_robot_request(self, r: m.RobotRequest, received: float) -> None:
        self._set_time(self._service_time(r.stamp), received)
        self.rec.log(L.EVENTS, rr.TextLog(f"robot request: {r.action} (by {r.requested_by})",
                                          level=rr.TextLogLevel.INFO))

    def _on_handover_outcome(self, o: m.HandoverOutcome, received: float) -> None:
        self._set_time(self._stamp(o.stamp), received)
        verdict = "success" if o.success else f"failure ({o.failure})"
        self.judged = True
        self._verdict = Verdict("success" if o.success else "failure", o.object, o.motion,
                                o.t_a if o.t_a >= 0 else None, o.failure)
        self.rec.log(L.OUTCOME, rr.TextLog(
            f"{o.object}, {o.motion}, seed {o.seed}: {verdict}, t_a {o.t_a:.2f} s",
            level=rr.TextLogLevel.INFO if o.success else rr.TextLogLevel.WARN))
        if not o.success:
            self._mark_failure(o.failure)

    def _mark_failure(self, failure: str) -> None:
        """The failing moment where a person looks first: a red cross, named by the
        failure, on the module's phase and on the largest pair distance (at the time set)."""
        phase = float(_PHASES.get(self._last_phase or "", 0))
        pairs = self._last_pairs
        distance = float(max(pairs)) if pairs is not None and len(pairs) else 0.0
        for path, value in ((L.FAILURE_PHASE, phase), (L.FAILURE_DISTANCE, distance)):
            self.rec.log(path, rr.Scalars(value), failure_marker(failure))

    def _on_object_selection(self, o: m.ObjectSelection, received: float) -> None:
        self._set_time(self._stamp(o.stamp), received)
        self.rec.log(L.EVENTS, rr.TextLog(f"operator: the person holds {o.object}",
                                          level=rr.TextLogLevel.INFO))

    def _on_person_hand(self, p: m.PersonHand, received: float) -> None:
        """The palm's true pose beside the bridge's measured one (L.PALM): their gap is
        the headset's error and delay."""
        self.out.add(L.PERSON_PALM, transform_columns, self._stamp(p.stamp), received,
                  p.palm_pose)

    def _on_headset_sent(self, h: m.HeadsetSent, received: float) -> None:
        """Lockstep bookkeeping between simbot and the bridge: counted, not drawn (the
        datagrams themselves show as the skeleton)."""

    def _on_event(self, e: m.Event, received: float, service: str) -> None:
        self._set_time(self._service_time(e.stamp), received)
        self.rec.log(L.EVENTS, rr.TextLog(f"[{e.source}] {e.code}: {e.detail}",
                                          level=_SEVERITY.get(e.severity, "INFO")))

    def _on_health(self, h: m.ServiceHealth, received: float, service: str) -> None:
        self._set_time(self._service_time(h.stamp), received)
        bad = {name: value for name, value in h.counters.items()
               if name.startswith(BAD_COUNTERS)}
        # The total is always there, zero included: a flat line says "nothing lost".
        self.rec.log(f"{L.COUNTERS}/{service}/total", rr.Scalars(float(sum(bad.values()))))
        for name, value in bad.items():
            self.rec.log(f"{L.COUNTERS}/{service}/{rr.escape_entity_path_part(name)}",
                         rr.Scalars(float(value)))

    def log_counters(self, counters: dict[str, int], received: float) -> None:
        """The recorder's own counters, as the services' health counters are logged."""
        # On the newest simulation time in lockstep, on its own clock in realtime (before
        # any message a segment's first counters would otherwise be at 1970).
        stamp = self.last_stamp if self.timing == "lockstep" else received
        self._on_health(m.ServiceHealth(stamp=stamp, service="recorder",
                                        counters=counters, last_error=""), received, "recorder")

    def _service_time(self, stamp: float) -> float:
        # Services stamp events and health with their wall clock; in lockstep they go on
        # the simulation timeline at the newest simulation time seen.
        return self.last_stamp if self.timing == "lockstep" else stamp

    def _set_time(self, t: float, received: float | None) -> None:
        if self.timing == "lockstep":
            self.rec.set_time(self.timeline, duration=t)
            if self.wall_origin is not None:
                self.rec.set_time(WALL_TIME, timestamp=self.wall_origin + t)
        else:
            self.rec.set_time(self.timeline, timestamp=t)
        if received is not None:
            self.rec.set_time("received", timestamp=received)

    def _springs_columns(self, rows: list) -> rr.ComponentColumnList:
        """The springs' arrows, fully red at the scale's spring_force_max."""
        return springs_columns(rows, self.scale.spring_force_max)

    # --- output --------------------------------------------------------------------------

    def _thresholds(self) -> None:
        # Constant lines beside their signals, every few seconds and at the end (a chunk
        # each time: not once per message, nor once per flush).
        self._thresholds_at = self.last_stamp
        self._set_time(self.last_stamp, None)
        sc = self.scale
        for path, value in ((L.ACTIVATE_DISTANCE, [sc.activate_distance]),
                            (L.CLOSE_DISTANCE, [sc.close_distance]),
                            (L.HAND_SPEED_THRESHOLD, [sc.activate_speed]),
                            (L.TORQUE_LIMIT, [1.0, -1.0]),
                            (L.CONTACT_TORQUE, [sc.contact_torque, -sc.contact_torque])):
            if value[0] > 0.0:  # (a threshold that is off is not drawn)
                self.rec.log(path, rr.Scalars(value))

    def take_verdict(self) -> Verdict | None:
        """How the handover ended, once, after its outcome was recorded (None before)."""
        verdict, self._verdict = self._verdict, None
        return verdict

    @property
    def object(self) -> str:
        return self._object or ""

    def restart(self, rec: rr.RecordingStream) -> None:
        """Go on in a new recording, or the same stream in a new file (a new segment,
        whose robot model is the session's model file), after a final flush into the old
        one: the static content and the object again, each series afresh."""
        self.rec = rec
        self._thresholds_at = -math.inf
        self.out.restart()
        self._object = self._last_phase = None
        self.log_static(model=False)

    def pending(self) -> int:
        """Rows waiting in the fullest buffer."""
        return self.out.pending()

    def flush(self, final: bool = False) -> None:
        """Send every buffered row as columns (`final`: the recording ends here)."""
        if self.out.hold() and (
                final or abs(self.last_stamp - self._thresholds_at) >= THRESHOLDS_EVERY_S):
            self._thresholds()
        self.out.send(self.rec)
