"""The MuJoCo model of a Franka arm (Panda or FR3, SimbotParams.robot) with its Franka Hand,
built from the model's URDF (shared.robot).

The URDF has collision meshes but no armature, joint damping or actuators; this module
adds them (torque motors on the 7 arm joints, one finger motor with the two fingers
coupled as on the real hand), a floor, the TCP and finger-pad sites, and collision
filtering: robot links never collide with each other, only with the world and with
whatever a scene adds (contype 2 / conaffinity 1 geoms).
"""

from __future__ import annotations

import re

import mujoco
import numpy as np

from shared.params import SimbotParams
from shared.robot import FRANKA_HAND, RobotModel, robot_model

ROBOT_CONTYPE, ROBOT_CONAFFINITY = 1, 2
WORLD_CONTYPE, WORLD_CONAFFINITY = 2, 1
FINGER_ACTUATOR = "finger_motor"
TCP_SITE = "tcp"
FINGER_DAMPING = 5.0  # N s/m: keeps the coupled fingers from ringing
FINGER_ARMATURE = 0.01
GRASP_IMPRATIO = 10.0  # frictional / normal constraint impedance: harder friction


def _urdf_for_mujoco(robot: RobotModel) -> str:
    """The URDF text with absolute mesh paths and without visuals (MuJoCo needs neither
    package:// URLs nor the COLLADA visual meshes)."""
    return re.sub(r"<visual\b.*?</visual>", "", robot.urdf_text(), flags=re.S)


def build_spec(params: SimbotParams) -> mujoco.MjSpec:
    """An editable MjSpec of the robot; scenes (simulated human, objects) add to it."""
    robot = robot_model(params.robot)
    arm_joints, finger_joints = robot.arm_joint_names, robot.finger_joint_names
    spec = mujoco.MjSpec.from_string(_urdf_for_mujoco(robot))
    spec.option.timestep = params.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # Grasps: MuJoCo's default pyramidal cone with impratio 1 lets a squeezed object creep
    # out of the fingers (soft friction); the elliptic cone with impratio 10 is MuJoCo's
    # advice for manipulation (docs/tuning.md, change 5).
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = GRASP_IMPRATIO
    spec.compiler.fusestatic = False

    for name, armature, damping in zip(arm_joints, params.armature, params.damping):
        joint = spec.joint(name)
        joint.armature = armature
        joint.damping = [damping, 0.0, 0.0]  # MuJoCo 4: (linear, quadratic, cubic)
        act = spec.add_actuator(name=f"{name}_motor", target=name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.ctrllimited = True
        i = arm_joints.index(name)
        act.ctrlrange = [-robot.limits.tau_max[i], robot.limits.tau_max[i]]
        act.gainprm[0] = 1.0

    for name in finger_joints:
        joint = spec.joint(name)
        joint.armature = FINGER_ARMATURE
        joint.damping = [FINGER_DAMPING, 0.0, 0.0]
    # The two fingers share one motor through a rack on the real hand: couple them (newer
    # MuJoCo versions turn the URDF <mimic> into this equality already).
    coupled = any(e.type == mujoco.mjtEq.mjEQ_JOINT and e.name1 == finger_joints[1]
                  for e in spec.equalities)
    if not coupled:
        spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1=finger_joints[1],
                          name2=finger_joints[0], data=[0, 1] + [0] * 10)
    finger = spec.add_actuator(name=FINGER_ACTUATOR, target=finger_joints[0],
                               trntype=mujoco.mjtTrn.mjTRN_JOINT)
    finger.ctrllimited = True
    finger.ctrlrange = [-2 * FRANKA_HAND.max_force, 2 * FRANKA_HAND.max_force]
    finger.gainprm[0] = 1.0

    hand = spec.body(robot.hand_frame)
    hand.add_site(name=TCP_SITE, pos=[0, 0, FRANKA_HAND.tcp_offset], size=[0.005, 0, 0])

    for body in spec.bodies:
        for geom in body.geoms:
            if body.name == robot.base_link:
                geom.contype, geom.conaffinity = 0, 0  # bolted to the floor
            else:
                geom.contype, geom.conaffinity = ROBOT_CONTYPE, ROBOT_CONAFFINITY
            if body.name in robot.finger_links:
                geom.friction = [1.0, 0.005, 0.0001]
                geom.condim = 4

    floor = spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE,
                                    size=[3, 3, 0.1], pos=[0, 0, -0.001])
    floor.contype, floor.conaffinity = WORLD_CONTYPE, WORLD_CONAFFINITY
    return spec


class ArmSim:
    """Indices into a compiled model: arm joints and motors, fingers, robot bodies."""

    def __init__(self, model: mujoco.MjModel, robot: RobotModel) -> None:
        self.model, self.robot = model, robot
        jid = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)
               for n in robot.arm_joint_names]
        self.arm_qpos = np.array([model.jnt_qposadr[j] for j in jid])
        self.arm_dof = np.array([model.jnt_dofadr[j] for j in jid])
        fid = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)
               for n in robot.finger_joint_names]
        self.finger_qpos = np.array([model.jnt_qposadr[j] for j in fid])
        self.finger_dof = np.array([model.jnt_dofadr[j] for j in fid])
        self.arm_act = np.array([
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{n}_motor")
            for n in robot.arm_joint_names
        ])
        self.finger_act = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, FINGER_ACTUATOR)
        robot_bodies = {
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)
            for n in robot.body_links
        }
        robot_bodies.discard(-1)
        self.robot_bodies = frozenset(robot_bodies)
