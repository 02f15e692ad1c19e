"""Where each stream lands in a recording, and the default layout of the viewer.

Every 3D entity lives under /world, in the robot base frame (the URDF's root link
`panda_link0` is tied to /world). Plots live under /plots, text logs under /log. The
robot meshes come from the URDF under /panda; its joints move through the transforms
logged under /robot/joints, one entity per joint.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from shared.params.declare import JOINTS, PAIRS
from shared.robot import PANDA

PAIR_NAMES = list(PAIRS)
ARM_JOINTS = PANDA.arm_joint_names  # the recorder takes its robot's own (--robot)
FINGER_JOINTS = PANDA.finger_joint_names
JOINT_SERIES = list(JOINTS)

BASE_LINK = PANDA.base_link
ROBOT_JOINTS = "/robot/joints"

# 3D scene
GRIPPER_POINTS = "/world/vmc/gripper_points"
TARGET_POINTS = "/world/vmc/target_points"
SPRINGS = "/world/vmc/springs"
REPULSORS = "/world/vmc/repulsors"
SKELETON_JOINTS = "/world/hand/skeleton/joints"
SKELETON_BONES = "/world/hand/skeleton/bones"
# The other hand, which a real headset tracks too (the simulated one has a right hand).
LEFT_SKELETON_JOINTS = "/world/hand/left_skeleton/joints"
LEFT_SKELETON_BONES = "/world/hand/left_skeleton/bones"
PALM = "/world/hand/palm"
OBJECT = "/world/hand/palm/object"
# A generated grasp's candidates, the chosen first: arrows along their approach.
GRASP_CANDIDATES = "/world/hand/palm/grasp_candidates"
GRASP_TARGET = "/world/hand/grasp"
# The simulated person's palm where it truly is (simbot following another simulator).
PERSON_PALM = "/world/person/palm"
PREVIEW = "/world/preview/grasp"
PREVIEW_GHOST = "/world/preview/grasp/ghost"

# plots
PAIR_DISTANCES = "/plots/distance/pairs"
ACTIVATE_DISTANCE = "/plots/distance/activate_below"
CLOSE_DISTANCE = "/plots/distance/close_below"
# Each VMC component's plots land where its declaration says (shared.params.controller:
# "force/spring_main" is /plots/force/spring_main).
REPULSOR_FORCE = "/plots/force/repulsors"
ALPHA_COMMANDED = "/plots/alpha/commanded"
ALPHA_USED = "/plots/alpha/controller"
SHIFT_COMMANDED = "/plots/alpha/shift"  # the gripper module's sideways search (m)
# Its search after a grasp that closed on nothing (m): across the pads, and deeper.
ACROSS_COMMANDED = "/plots/alpha/across_pads"
DEEPER_COMMANDED = "/plots/alpha/deeper"
MODULE_PHASE = "/plots/gripper_module/phase"
# The failing moment of a failed handover, a red cross on the phase and the pair distances.
FAILURE_PHASE = "/plots/gripper_module/failure"
FAILURE_DISTANCE = "/plots/distance/failure"
HAND_SPEED_MODULE = "/plots/hand_speed/module"
HAND_SPEED_BRIDGE = "/plots/hand_speed/bridge"
HAND_SPEED_THRESHOLD = "/plots/hand_speed/threshold"
TORQUE_RATIO = "/plots/torque/commanded_over_limit"
TORQUE_LIMIT = "/plots/torque/limit"
TORQUE_APPLIED = "/plots/torque_applied/joints"
# The robot's external torque (JointState.tau_ext) and the module's pressing threshold
# (gripper.contact_torque): what tells a finger on top from springs at rest.
TORQUE_EXTERNAL = "/plots/torque_external/joints"
CONTACT_TORQUE = "/plots/torque_external/pressing_above"
TICK_LATENCY = "/plots/controller/compute_us"
CLIPPED = "/plots/controller/clipped"
GRIPPER_WIDTH = "/plots/gripper/width"
COUNTERS = "/plots/counters"

# The legend's names of the one-line plots.
SERIES_NAMES = {ACTIVATE_DISTANCE: "activation", CLOSE_DISTANCE: "closing",
                HAND_SPEED_THRESHOLD: "activation threshold",
                HAND_SPEED_MODULE: "gripper module", HAND_SPEED_BRIDGE: "bridge (grasp point)",
                ALPHA_COMMANDED: "commanded", ALPHA_USED: "controller",
                SHIFT_COMMANDED: "sideways shift", ACROSS_COMMANDED: "across the pads",
                DEEPER_COMMANDED: "deeper"}

# text
EVENTS = "/log/events"
TRANSITIONS = "/log/gripper_module"
COMMANDS = "/log/gripper_commands"
OUTCOME = "/log/outcome"
RECORDER_LOG = "/log/recorder"


def _plot(name: str, origin: str, legend: bool = True) -> rrb.TimeSeriesView:
    corner = rrb.PlotLegend(corner=rrb.Corner2D.LeftTop, visible=legend)
    return rrb.TimeSeriesView(name=name, origin=origin, plot_legend=corner)


def blueprint() -> rrb.Blueprint:
    """The 3D scene and the event log on the left; on the right, tabs of three or four
    plots each, read at a glance at 1280x800: the handover's story (the module's phase,
    the pair distances against its thresholds, the hand's speed against its threshold,
    alpha), the forces and torques against their limits, and the cell's health (the
    controller's tick, dropped or invalid messages, the gripper)."""
    scene = rrb.Spatial3DView(
        name="scene", origin="/",
        contents=["+ /**", "- /plots/**", "- /log/**", "- /panda/collision_geometries/**"])
    story = rrb.Vertical(
        _plot("gripper module phase", "/plots/gripper_module", legend=False),
        _plot("distances (m)", "/plots/distance"),
        _plot("hand speed |v_h| (m/s)", "/plots/hand_speed"),
        _plot("alpha (m)", "/plots/alpha"), name="handover")
    forces = rrb.Vertical(
        _plot("forces (N)", "/plots/force"),
        _plot("torque / limit", "/plots/torque", legend=False),
        _plot("applied torques (Nm)", "/plots/torque_applied", legend=False),
        _plot("external torques (Nm)", "/plots/torque_external", legend=False),
        _plot("joint-space components (Nm)", "/plots/joint_space", legend=False),
        name="forces and torques")
    health = rrb.Vertical(
        _plot("controller tick (us)", "/plots/controller"),
        _plot("dropped / invalid messages", COUNTERS),
        _plot("gripper width (m)", "/plots/gripper", legend=False),
        _plot("energy (J)", "/plots/energy", legend=False), name="health")
    logs = rrb.Tabs(rrb.TextLogView(name="events", origin="/log"),
                    rrb.TextLogView(name="gripper module", origin=TRANSITIONS),
                    rrb.TextLogView(name="outcome", origin=OUTCOME))
    # The side panels folded away: at 1280x800 the plots and their legends need the room.
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(scene, logs, row_shares=[3, 1]),
                       rrb.Tabs(story, forces, health, active_tab=0),
                       column_shares=[1, 1]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"))
