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
MODULE_PHASE = "/plots/gripper_module/phase"
HAND_SPEED_MODULE = "/plots/hand_speed/module"
HAND_SPEED_BRIDGE = "/plots/hand_speed/bridge"
HAND_SPEED_THRESHOLD = "/plots/hand_speed/threshold"
TORQUE_RATIO = "/plots/torque/commanded_over_limit"
TORQUE_LIMIT = "/plots/torque/limit"
TORQUE_APPLIED = "/plots/torque_applied/joints"
TICK_LATENCY = "/plots/controller/compute_us"
CLIPPED = "/plots/controller/clipped"
GRIPPER_WIDTH = "/plots/gripper/width"
COUNTERS = "/plots/counters"

# text
EVENTS = "/log/events"
TRANSITIONS = "/log/gripper_module"
COMMANDS = "/log/gripper_commands"
OUTCOME = "/log/outcome"
RECORDER_LOG = "/log/recorder"


def blueprint() -> rrb.Blueprint:
    """The 3D scene on the left, the plots a person reads during a handover on the right,
    the text logs below the scene."""
    scene = rrb.Spatial3DView(
        name="scene", origin="/",
        contents=["+ /**", "- /plots/**", "- /log/**", "- /panda/collision_geometries/**"])
    plots = rrb.Vertical(
        rrb.TimeSeriesView(name="pair distances (m)", origin="/plots/distance"),
        rrb.TimeSeriesView(name="forces (N)", origin="/plots/force"),
        rrb.TimeSeriesView(name="hand speed |v_h| (m/s)", origin="/plots/hand_speed"),
        rrb.TimeSeriesView(name="alpha (m)", origin="/plots/alpha"),
        rrb.TimeSeriesView(name="gripper module phase", origin="/plots/gripper_module"),
        rrb.TimeSeriesView(name="torque / limit", origin="/plots/torque"),
        rrb.TimeSeriesView(name="controller tick (us)", origin="/plots/controller"),
        rrb.TimeSeriesView(name="dropped / invalid messages", origin=COUNTERS),
    )
    more = rrb.Tabs(
        rrb.TextLogView(name="events", origin="/log"),
        rrb.TimeSeriesView(name="applied torques (Nm)", origin="/plots/torque_applied"),
        rrb.TimeSeriesView(name="energy (J)", origin="/plots/energy"),
        rrb.TimeSeriesView(name="joint-space components (Nm)", origin="/plots/joint_space"),
        rrb.TimeSeriesView(name="gripper width (m)", origin="/plots/gripper"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(scene, more, row_shares=[3, 1]), plots,
                       column_shares=[3, 2]),
        collapse_panels=False)
