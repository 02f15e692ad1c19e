"""The simulated human in the MuJoCo scene: a kinematic hand holding a catalog object.

The hand is a mocap body (it moves exactly as the motion script says, whatever touches
it) with a palm and five digits as collision geometry (shared.hand_model: the same
joints the simulated headset reports). The object is a free body, held
to the palm by a weld until the human lets go; then it is on its own (gravity, the
gripper's fingers). `HumanScene.contacts` classifies MuJoCo's contacts the way the
HandoverSim judge needs them.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np

from shared.catalog import CatalogObject
from shared.geometry import matrix_to_quat
from shared.hand_model import FINGER_RADIUS, PALM_HALF, digit_capsules
from shared.jit import kernel
from shared.shapes import convex_parts

HAND_BODY, OBJECT_BODY, HOLD_WELD = "human_hand", "held_object", "human_hold"
# Collision bits: the robot is contype 1 / conaffinity 2, the world 2 / 1 (model.py). The
# hand touches the robot only; the object touches the robot and the world, not the hand
# that holds it (the weld does the holding).
HAND_CONTYPE, HAND_CONAFFINITY = 4, 1
OBJECT_CONTYPE, OBJECT_CONAFFINITY = 2, 3
# A pair is measured unless its lower bound exceeds the nearest distance so far by more than
# this: far above the narrow phase's own tolerance (MuJoCo's ccd_tolerance, 1e-6 m), so a
# pair left out would have measured at least that distance.
BOUND_SLACK_M = 1e-5
# MuJoCo's soft contacts are set in acceleration (solref's time constant, 20 ms by default):
# in force they are as stiff as the object is heavy. The Franka Hand's 20 N squeeze sank
# the pads 4.6 mm into each side of the 15 g pen, the fingers closed to 0.4 cm on its
# 1.2 cm and it fell (0 of 20). An object lighter than this gets a shorter time constant,
# as stiff in force as an object of this mass (the spoon, the lightest of the paper's).
LIGHT_CONTACT_MASS_KG = 0.04
DEFAULT_CONTACT_TIME_S = 0.02  # MuJoCo's solref[0]
SHAPES = {"box": mujoco.mjtGeom.mjGEOM_BOX, "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
          "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE}


def _wxyz(q_xyzw: np.ndarray) -> list[float]:
    return [float(q_xyzw[3]), float(q_xyzw[0]), float(q_xyzw[1]), float(q_xyzw[2])]


def add_human(spec: mujoco.MjSpec, obj: CatalogObject, palm: np.ndarray) -> None:
    """Add the hand (at the 4x4 palm pose, base frame) and the object it holds."""
    hand = spec.worldbody.add_body(name=HAND_BODY, mocap=True, pos=palm[:3, 3].tolist(),
                                   quat=_wxyz(matrix_to_quat(palm[:3, :3])))
    geoms = [hand.add_geom(name="palm", type=mujoco.mjtGeom.mjGEOM_BOX,
                           size=list(PALM_HALF), pos=[0, 0, -PALM_HALF[2]])]
    for name, (start, end) in digit_capsules().items():
        geoms.append(hand.add_geom(
            name=f"finger_{name}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[float(v) for v in (*start, *end)], size=[FINGER_RADIUS, 0, 0]))
    for g in geoms:
        g.contype, g.conaffinity = HAND_CONTYPE, HAND_CONAFFINITY
        g.rgba = [0.93, 0.76, 0.62, 1.0]

    pose = palm @ obj.in_palm.matrix()
    body = spec.worldbody.add_body(name=OBJECT_BODY, pos=pose[:3, 3].tolist(),
                                   quat=_wxyz(matrix_to_quat(pose[:3, :3])))
    body.add_freejoint()
    for g in _object_geoms(spec, body, obj):
        g.friction, g.condim = [obj.friction, 0.005, 0.0001], 4
        g.contype, g.conaffinity = OBJECT_CONTYPE, OBJECT_CONAFFINITY
        g.rgba = [0.8, 0.6, 0.3, 1.0]
        if obj.mass < LIGHT_CONTACT_MASS_KG:
            g.solref = [contact_time_constant(obj.mass), 1.0]
    # Weld data: anchor (3), relative pose (3 + 4; all zeros: take it from the model's
    # reference configuration, i.e. as placed here), torque scale.
    weld = spec.add_equality(type=mujoco.mjtEq.mjEQ_WELD, name=HOLD_WELD,
                             name1=OBJECT_BODY, name2=HAND_BODY,
                             objtype=mujoco.mjtObj.mjOBJ_BODY, data=[0.0] * 10 + [1.0, 0.0])
    weld.solref = [0.005, 1.0]  # a firm grip: 5 ms time constant (MuJoCo's default: 20)


def contact_time_constant(mass: float) -> float:
    """solref's time constant (s) for an object of `mass` (kg): MuJoCo's default, or for
    one lighter than LIGHT_CONTACT_MASS_KG the shorter one that makes its contact as stiff
    in force (stiffness in acceleration ~ 1 / tau^2, in force ~ mass / tau^2)."""
    if mass >= LIGHT_CONTACT_MASS_KG:
        return DEFAULT_CONTACT_TIME_S
    return DEFAULT_CONTACT_TIME_S * math.sqrt(mass / LIGHT_CONTACT_MASS_KG)


def _object_geoms(spec: mujoco.MjSpec, body: mujoco.MjsBody, obj: CatalogObject) -> list:
    """The object's collision geometry: its primitive, or a mesh's convex parts (MuJoCo
    collides a mesh as its hull), the mass shared by the parts' volumes."""
    if obj.shape in SHAPES:
        size = list(obj.size) + [0.0] * (3 - len(obj.size))
        return [body.add_geom(name="object", type=SHAPES[obj.shape], size=size,
                              mass=obj.mass)]
    parts = convex_parts(obj.geometry())
    volumes = np.array([max(p.volume, 1e-12) for p in parts])
    out = []
    for i, (part, volume) in enumerate(zip(parts, volumes)):
        spec.add_mesh(name=f"object_part{i}", uservert=part.vertices.ravel().tolist(),
                      userface=part.faces.ravel().tolist())
        out.append(body.add_geom(name=f"object_part{i}", type=mujoco.mjtGeom.mjGEOM_MESH,
                                 meshname=f"object_part{i}",
                                 mass=float(obj.mass * volume / volumes.sum())))
    return out


class SceneContacts(NamedTuple):
    left_on_object: bool
    right_on_object: bool
    robot_touches_hand: bool
    object_height: float


class HumanScene:
    """Handles into a compiled model with the human added (see `add_human`)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData,
                 robot_bodies: frozenset[int],
                 finger_links: tuple[str, str] = ("panda_leftfinger", "panda_rightfinger"),
                 ) -> None:
        self.model, self.data = model, data
        self.hand = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, HAND_BODY)
        self.mocap = int(model.body_mocapid[self.hand])
        # The hand's rows of MjData's arrays, as views (they live as long as the data).
        self._mocap_pos = data.mocap_pos[self.mocap]
        self._mocap_quat = data.mocap_quat[self.mocap]
        self.object = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
        self.weld = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, HOLD_WELD)
        self.robot_bodies = robot_bodies
        left, right = finger_links
        self.left = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, left)
        self.right = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, right)
        self.data.eq_active[self.weld] = 1  # held, at the pose the scene was built with
        self._rotation: np.ndarray | None = None
        colliding = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
        bodies = model.geom_bodyid
        self.robot_geoms = [g for g in range(model.ngeom)
                            if colliding[g] and int(bodies[g]) in robot_bodies]
        self.hand_geoms = [g for g in range(model.ngeom) if int(bodies[g]) == self.hand]
        self._fromto = np.zeros(6)
        hand = np.array(self.hand_geoms)
        self._hand_index = hand
        self._robot_index = np.array(self.robot_geoms)
        self._hand_box = model.geom_type[hand] == mujoco.mjtGeom.mjGEOM_BOX
        self._hand_size = model.geom_size[hand].copy()

    def move_hand(self, palm: np.ndarray) -> None:
        self._mocap_pos[:] = palm[:3, 3]
        rotation = palm[:3, :3]
        # The bytes first: equal bytes are equal arrays, and cost a tenth of array_equal.
        if self._rotation is None or (rotation.tobytes() != self._rotation.tobytes()
                                      and not np.array_equal(rotation, self._rotation)):
            # A tremor moves the hand every tick but turns it only during a rotation.
            self._rotation = rotation.copy()
            self._mocap_quat[:] = _wxyz(matrix_to_quat(rotation))

    def release(self) -> None:
        self.data.eq_active[self.weld] = 0

    def regrasp(self, palm: np.ndarray, object_in_palm: np.ndarray) -> None:
        """The hand at `palm` holds the object again, at `object_in_palm` (the pose the
        hold was made with, so that the weld starts satisfied), at rest."""
        self.place_object(palm @ object_in_palm)
        self._rotation = None
        self.move_hand(palm)
        self.data.eq_active[self.weld] = 1

    def place_object(self, pose: np.ndarray) -> None:
        """Put the object at the 4x4 pose (base frame), at rest."""
        joint = int(self.model.body_jntadr[self.object])
        qpos, dof = int(self.model.jnt_qposadr[joint]), int(self.model.jnt_dofadr[joint])
        self.data.qpos[qpos:qpos + 3] = pose[:3, 3]
        self.data.qpos[qpos + 3:qpos + 7] = _wxyz(matrix_to_quat(pose[:3, :3]))
        self.data.qvel[dof:dof + 6] = 0.0

    @property
    def held(self) -> bool:
        return bool(self.data.eq_active[self.weld])

    def object_pose(self) -> np.ndarray:
        out = np.eye(4)
        out[:3, :3] = self.data.xmat[self.object].reshape(3, 3)
        out[:3, 3] = self.data.xpos[self.object]
        return out

    def distance_to_hand(self, point: np.ndarray) -> float:
        """The distance (m) from a point (base frame) to the hand's palm, fingers and thumb
        (0 inside)."""
        d = self.data
        return _distance_to_geoms(np.asarray(point, dtype=float), d.geom_xpos, d.geom_xmat,
                                  self._hand_index, self._hand_size, self._hand_box)

    def clearance(self, upto: float) -> float:
        """The smallest distance (m) between any robot collision geometry and the hand's
        (palm, fingers, thumb), or `upto` if none is nearer. Only the pairs whose bounding
        spheres come within `upto` are measured exactly (a pair costs ~5 us), nearest
        sphere first; a pair that cannot come nearer than the nearest so far (by the
        distance from the robot geom's centre to the hand geom, less its bounding radius)
        is not measured, as it would not change it."""
        m, d = self.model, self.data
        robot, hand = self._robot_index, self._hand_index
        # Every pair's bounding-sphere gap and bound at once; the nearest spheres first.
        gaps, bounds = _pair_gaps(d.geom_xpos, d.geom_xmat, m.geom_rbound, robot, hand,
                                  self._hand_size, self._hand_box)
        order = np.argsort(gaps, axis=None)
        sorted_gaps = gaps.ravel()[order]
        within = int(np.searchsorted(sorted_gaps, upto, side="left"))  # the gaps below upto
        order = order[:within]
        bounds = bounds.ravel()[order]
        best = upto
        for flat, gap, bound in zip(order.tolist(), sorted_gaps[:within].tolist(),
                                    bounds.tolist()):
            if gap >= best:
                break
            if bound >= best + BOUND_SLACK_M:
                continue  # it would measure at least `best`: no change
            i, j = divmod(flat, len(hand))
            best = min(best, mujoco.mj_geomDistance(m, d, int(robot[i]), int(hand[j]), best,
                                                    self._fromto))
        return max(best, 0.0)

    def contacts(self) -> SceneContacts:
        left = right = touch = False
        # The bodies of every contact's two geoms in one lookup: a wrapper per contact
        # (data.contact[i]) costs more than the rest of the loop.
        bodies = self.model.geom_bodyid[self.data.contact.geom].tolist() \
            if self.data.ncon else ()
        for geom_bodies in bodies:
            pair = set(geom_bodies)
            if self.object in pair:
                left |= self.left in pair
                right |= self.right in pair
            if self.hand in pair and pair & self.robot_bodies:
                touch = True
        return SceneContacts(left, right, touch, float(self.data.xpos[self.object][2]))


@kernel()
def _distance_to_geoms(point, xpos, xmat, index, size, is_box):
    """The smallest distance from `point` to the boxes and z-axis capsules `index` (0
    inside one): _distance_to_geom of each."""
    nearest = np.inf
    local = np.zeros(3)
    for n in range(index.shape[0]):
        nearest = min(nearest, _distance_to_geom(point, xpos, xmat, index[n], size[n],
                                                 is_box[n], local))
    return nearest


@kernel()
def _pair_gaps(xpos, xmat, rbound, robot, hand, size, is_box):
    """(gaps, bounds), each (robot, hand) m: the gap between each pair's bounding spheres
    (the same numbers as numpy's norm of the centres' difference, less both radii), and a
    lower bound of its distance: from the robot geom's centre to the hand geom, less the
    robot geom's bounding radius (every point of it lies within that radius of its
    centre)."""
    gaps = np.empty((robot.shape[0], hand.shape[0]))
    bounds = np.empty((robot.shape[0], hand.shape[0]))
    local = np.zeros(3)
    for i in range(robot.shape[0]):
        r = robot[i]
        for n in range(hand.shape[0]):
            h = hand[n]
            x, y, z = xpos[r, 0] - xpos[h, 0], xpos[r, 1] - xpos[h, 1], xpos[r, 2] - xpos[h, 2]
            gaps[i, n] = math.sqrt(x * x + y * y + z * z) - rbound[r] - rbound[h]
            bounds[i, n] = _distance_to_geom(xpos[r], xpos, xmat, h, size[n], is_box[n],
                                             local) - rbound[r]
    return gaps, bounds


@kernel()
def _distance_to_geom(point, xpos, xmat, g, size, is_box, local):
    """The distance from `point` to geom g, a box (half sizes size[:3]) or a z-axis capsule
    (radius size[0], half length size[1]), 0 inside: the point in the geom's frame (into
    the scratch `local`), then the box's or the capsule's distance."""
    for i in range(3):
        acc = 0.0
        for j in range(3):
            acc += xmat[g, 3 * j + i] * (point[j] - xpos[g, j])
        local[i] = acc
    if is_box:
        sq = 0.0
        for i in range(3):
            out = max(abs(local[i]) - size[i], 0.0)
            sq += out * out
        return math.sqrt(sq)
    axial = min(max(local[2], -size[1]), size[1])
    z = local[2] - axial
    return max(math.sqrt(local[0] * local[0] + local[1] * local[1] + z * z) - size[0], 0.0)
