"""Two-finger grasps generated from an object's shape (the paper's future work: "grasp
generation methods", not a grasp written by hand per object).

Candidates are antipodal pairs: a point sampled on the surface, the ray from it into the
object along its inward normal, the point where that ray leaves, and both normals within
a friction cone of the line between them; the pair must fit the Franka Hand's opening with
room to spare. Each pair is turned about its finger axis through `approaches` directions;
a direction is kept when the open hand (fingers and body, as boxes of sample points) stays
off the object and off the person's hand. The kept ones are scored for

- contact: how much of both finger pads lies on the object (a face-centred grasp: 1);
- clearance: how far the robot's hand stays from the person's (saturating);
- away: how squarely it comes from the side away from the palm (the person's hand);
- centre: how near the object's centre it holds it, across the approach (less torque);
- depth: how near the TCP sits to `grasp_depth` past the object's near side;
- wrist: how little the robot's wrist turns from its start to take it;

and the best comes first. Frames: the object's (shared.shapes); a grasp is the TCP pose
in it (z from the hand base toward the fingertips, y along the finger travel), the way the
catalog writes grasps. Pure numpy: an object's candidates are made once, off the 1 kHz
path; `GraspChoices` re-scores a few kept ones for each new pose of the held object (the
wrist part is the only one that changes when the person turns the object in their hand).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from shared.robot import FRANKA_HAND

if TYPE_CHECKING:  # imported where used: a catalog read from the cache needs neither
    import trimesh


@dataclass(frozen=True)
class GraspGenParams:
    """samples: surface points tried as a first contact. approaches: directions per pair
    about its finger axis. max_width (m): the widest pair kept, the opening less room to
    close around it; min_width (m): the thinnest. friction_cone_deg: how far each normal
    may lean off the finger axis. hand_clearance (m): the robot's open hand keeps at least
    this from the person's; clearance_full (m): beyond it clearance scores no higher.
    object_margin (m): the open hand keeps this off the object. pitch (m): the inside
    test's voxel. grasp_depth (m): how far past the object's near side the TCP best
    sits. finalists: how many of the best by the other parts have their pads' contact
    measured. weights: contact, clearance, away, centre, depth, wrist. seed: the
    sampling's."""

    samples: int = 400
    approaches: int = 24
    max_width: float = FRANKA_HAND.max_width - 0.01
    min_width: float = 0.002
    friction_cone_deg: float = 15.0
    hand_clearance: float = 0.02
    clearance_full: float = 0.05
    object_margin: float = 0.002
    pitch: float = 0.002
    grasp_depth: float = 0.02
    finalists: int = 256
    weights: tuple[float, ...] = (1.0, 2.0, 1.0, 0.25, 0.5, 0.5)
    seed: int = 0


DEFAULT_PARAMS = GraspGenParams()


@dataclass(frozen=True)
class GraspCandidate:
    """A TCP pose in the object's frame (4x4), the pair's width (m), its score and the
    score's parts (contact, clearance, away, centre, depth, wrist), the clearance (m) to
    the person's hand, the tilt (deg) it may take about its finger axis and still be kept
    (the catalog's grasp_tilt), and (the best only) `depth`: how far short of it along the
    approach (m) the closing pads still meet the object (`approach_depth`)."""

    pose: np.ndarray
    width: float
    score: float
    parts: tuple[float, ...]
    clearance: float
    tilt_deg: float
    depth: float = 0.0


# The Franka Hand as boxes in the TCP frame: (centre, half sizes), the fingers' at an
# opening w placed by `_gripper_points`. Fingers: 2.2 cm across the pads (x), 1 cm thick,
# from the hand body (5.4 cm behind the TCP) to 1 cm past it. Body: 6 x 20 cm, 6 cm deep.
FINGER_HALF = (0.011, 0.005, 0.032)
FINGER_Z = -0.022
BODY = ((0.0, 0.0, -FRANKA_HAND.tcp_offset + 0.03), (0.031, 0.102, 0.03))
# Pad points about the TCP: across the pad (x) its 1.8 cm width widened by 1 cm either way,
# as far as the headset may misplace the hand, so that a grasp that lands that far off
# still has the pads on the object; along it (z) the pad's length.
PAD_X, PAD_Z = (-0.019, -0.0095, 0.0, 0.0095, 0.019), (-0.007, 0.0, 0.007)
PAD_GIVE = 0.002  # m: a pad point this near the surface touches it (the rubber gives)


def generate(surface: trimesh.Trimesh, hand_points: np.ndarray, hand_radius: float,
             palm_normal: np.ndarray, params: GraspGenParams = DEFAULT_PARAMS,
             robot_tcp: np.ndarray | None = None) -> list[GraspCandidate]:
    """The object's grasp candidates, best first (none: no pair fits the hand).

    `surface`: the closed object surface (shared.shapes). `hand_points` (N, 3) and
    `hand_radius` (m): the person's hand as spheres in the object's frame. `palm_normal`:
    the palm's normal (out of the palm, toward the object) in the object's frame.
    `robot_tcp` (3x3, optional): the robot's TCP orientation at its start, in the object's
    frame as the person offers it; the less a grasp turns the wrist from it, the better."""
    first, second = antipodal_pairs(surface, params)
    if not len(first):
        return []
    widths = np.linalg.norm(second - first, axis=1)
    axes = (second - first) / widths[:, None]
    angles = np.linspace(0.0, 2 * math.pi, params.approaches, endpoint=False)
    poses = _tcps(0.5 * (first + second), axes, angles)  # (pairs, approaches, 4, 4)
    inside = Occupancy(surface, params.pitch)
    valid, clearance = _judge(poses, widths, inside, hand_points, hand_radius, params)
    if not valid.any():
        return []
    parts = _parts(poses, clearance, surface, palm_normal, robot_tcp, params)
    weights = np.asarray(params.weights)
    # The pads' contact is exact (rays) and the dearest part: only the best by the rest.
    pre = np.where(valid, parts[..., 1:] @ weights[1:], -np.inf)
    order = np.argsort(-pre, axis=None)[:min(params.finalists, int(valid.sum()))]
    ks, as_ = np.unravel_index(order, valid.shape)
    parts[ks, as_, 0] = pad_contact(surface, poses[ks, as_])
    scores = parts @ weights / weights.sum()
    tilts = _tilts(valid, 360.0 / params.approaches)
    out = [GraspCandidate(poses[k, a], float(widths[k]), float(scores[k, a]),
                          tuple(float(v) for v in parts[k, a]), float(clearance[k, a]),
                          float(tilts[k, a]))
           for k, a in zip(ks, as_) if parts[k, a, 0] > 0.0]
    out.sort(key=lambda c: -c.score)
    if out:
        out[0] = replace(out[0], depth=approach_depth(surface, out[0].pose))
    return out


@dataclass(frozen=True)
class GraspChoices:
    """An object's kept candidates, for choosing again as the person turns it: TCP poses
    in the object's frame (N, 4, 4), best first as generated; each one's width (m), depth
    (m, `approach_depth`) and tilt (deg); its score less the wrist part (`fixed`: the
    parts that move with the object and the hand, so a turn leaves them as they are);
    the wrist part's weight in the score, and the robot's TCP orientation at its start
    (3x3, base frame) the wrist's turn is measured from."""

    poses: np.ndarray
    widths: np.ndarray
    depths: np.ndarray
    tilts: np.ndarray
    fixed: np.ndarray
    wrist_weight: float
    robot_tcp: np.ndarray

    def scores(self, object_in_base: np.ndarray) -> np.ndarray:
        """(N,): each candidate's score with the object at `object_in_base` (4x4)."""
        in_base = np.einsum("ij,njk->nik", object_in_base[:3, :3], self.poses[:, :3, :3])
        return self.fixed + self.wrist_weight * wrist_scores(in_base, self.robot_tcp)


def wrist_scores(rotations: np.ndarray, robot_tcp: np.ndarray) -> np.ndarray:
    """1 - (the wrist's turn from `robot_tcp` (3x3) to each of `rotations` (..., 3, 3),
    one frame) / 180 degrees, the hand's half turn about z counted as no turn (its
    fingers swap: shared.grasp)."""
    relative = np.einsum("ji,...jl->...il", robot_tcp, rotations)
    trace = np.trace(relative, axis1=-2, axis2=-1)
    # The half turn about z negates the first two columns: its trace is 2 r_zz - trace.
    flipped = 2.0 * relative[..., 2, 2] - trace
    cos = np.clip((np.maximum(trace, flipped) - 1.0) / 2.0, -1.0, 1.0)
    return 1.0 - np.arccos(cos) / math.pi


def diverse(candidates: list[GraspCandidate], n: int, angle_deg: float = 20.0,
            distance: float = 0.015) -> list[GraspCandidate]:
    """At most `n` of `candidates` (best first), each unlike those before it: its
    approach or finger axis more than `angle_deg` off theirs, or its TCP farther than
    `distance` (m); the neighbours of one grasp are no choice when the object turns."""
    cos = math.cos(math.radians(angle_deg))
    kept: list[GraspCandidate] = []
    for c in candidates:
        if all(_unlike(c.pose, k.pose, cos, distance) for k in kept):
            kept.append(c)
            if len(kept) == n:
                break
    return kept


def _unlike(a: np.ndarray, b: np.ndarray, cos: float, distance: float) -> bool:
    same_approach = float(a[:3, 2] @ b[:3, 2]) > cos
    same_fingers = abs(float(a[:3, 1] @ b[:3, 1])) > cos  # either finger order
    near = float(np.linalg.norm(a[:3, 3] - b[:3, 3])) < distance
    return not (same_approach and same_fingers and near)


def _parts(poses: np.ndarray, clearance: np.ndarray, surface: trimesh.Trimesh,
           palm_normal: np.ndarray, robot_tcp: np.ndarray | None,
           params: GraspGenParams) -> np.ndarray:
    """(K, A, 6): every score part but contact (ones, filled in for the finalists)."""
    away = -np.asarray(palm_normal, dtype=float) / np.linalg.norm(palm_normal)
    return np.stack([np.ones(poses.shape[:2]),
                     np.minimum(1.0, clearance / params.clearance_full),
                     0.5 * (1.0 + poses[..., :3, 2] @ away),
                     _centred(poses, surface),
                     _depth_score(poses, surface, params.grasp_depth),
                     _wrist_score(poses, robot_tcp)], axis=-1)


def approach_depth(surface: trimesh.Trimesh, pose: np.ndarray, step: float = 0.002,
                   longest: float = 0.08) -> float:
    """How far (m) the TCP may stop short of `pose`, back along its approach, and both
    pads still meet the object as the fingers close: the depth within which closing early
    still grasps (a pen: about its radius; a box from above: how deep the grasp sits
    under its top, and half a pad)."""
    shifts = np.arange(0.0, longest + step / 2, step)
    back = np.repeat(pose[None], len(shifts), axis=0)
    back[:, :3, 3] -= shifts[:, None] * pose[:3, 2]
    sides = _pad_sides(surface, back)
    short = np.flatnonzero(sides.min(axis=0) <= 0.0)
    if not len(short):
        return float(shifts[-1])
    return float(shifts[short[0] - 1]) if short[0] > 0 else 0.0


def pad_contact(surface: trimesh.Trimesh, poses: np.ndarray) -> np.ndarray:
    """Per grasp, the fraction of pad points that meet the object as the fingers close:
    each point's ray along the closing direction hits within PAD_GIVE of the first hit of
    its pad (a flat face under the whole pad: 1; an edge or a curve: less)."""
    return _pad_sides(surface, poses).mean(axis=0)


def _pad_sides(surface: trimesh.Trimesh, poses: np.ndarray) -> np.ndarray:
    """(2, P): each pad's fraction of points that meet the object (see pad_contact)."""
    pads = np.array([(x, 0.0, z) for x in PAD_X for z in PAD_Z])
    out = np.zeros((2, len(poses)))
    for i, side in enumerate((1.0, -1.0)):
        start = pads + [0.0, side * (0.5 * FRANKA_HAND.max_width + 0.01), 0.0]
        origins = _placed(poses, start)
        closing = np.broadcast_to(-side * poses[:, None, :3, 1], origins.shape)
        t, _ = first_hits(origins.reshape(-1, 3), closing.reshape(-1, 3),
                          surface.triangles)
        t = t.reshape(len(poses), -1)
        met = np.isfinite(t) & (t <= t.min(axis=1, keepdims=True) + PAD_GIVE)
        out[i] = np.mean(met, axis=1)
    return out


def antipodal_pairs(surface: trimesh.Trimesh, params: GraspGenParams,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Contact pairs (first points (K, 3), second points (K, 3)) that fit the opening."""
    import trimesh

    rng = np.random.default_rng(params.seed)
    points, faces = trimesh.sample.sample_surface(surface, params.samples,
                                                  seed=int(rng.integers(2**31)))
    normals = surface.face_normals[faces]
    t, hit_face = first_hits(points - 1e-5 * normals, -normals, surface.triangles)
    ok = np.isfinite(t)
    width = np.where(ok, t, np.inf)
    far_normals = surface.face_normals[np.where(ok, hit_face, 0)]
    cos_cone = math.cos(math.radians(params.friction_cone_deg))
    # The ray runs along -n, so the far normal must point along it (-n) within the cone.
    antipodal = np.einsum("ij,ij->i", far_normals, -normals) >= cos_cone
    keep = ok & antipodal & (width >= params.min_width) & (width <= params.max_width)
    first = points[keep]
    return first, first - width[keep, None] * normals[keep]


def _tcps(centres: np.ndarray, axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """TCP poses (K, A, 4, 4): at each pair's centre, finger axis y along the pair, the
    approach z turned through `angles` about it."""
    helper = np.where(np.abs(axes[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(axes, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(axes, u)
    z = np.cos(angles)[None, :, None] * u[:, None] + np.sin(angles)[None, :, None] * v[:, None]
    y = np.broadcast_to(axes[:, None], z.shape)
    out = np.zeros((*z.shape[:2], 4, 4))
    out[..., :3, 0], out[..., :3, 1], out[..., :3, 2] = np.cross(y, z), y, z
    out[..., :3, 3] = centres[:, None]
    out[..., 3, 3] = 1.0
    return out


def _tilts(valid: np.ndarray, step_deg: float) -> np.ndarray:
    """(K, A): how far (deg, at most 20) each approach may turn either way about its
    finger axis and stay valid: the grasp's tilt, as the catalog's grasp_tilt."""
    n = valid.shape[1]
    steps = np.zeros(valid.shape, dtype=int)
    both = valid.copy()
    for k in range(1, n // 2):
        both &= np.roll(valid, k, axis=1) & np.roll(valid, -k, axis=1)
        steps += both
    return np.minimum(20.0, steps * step_deg)


def _centred(poses: np.ndarray, surface: trimesh.Trimesh) -> np.ndarray:
    """1 at the object's centre, across the approach; 0 half its size away from it."""
    centre = surface.center_mass if surface.is_volume else surface.bounds.mean(axis=0)
    offset = poses[..., :3, 3] - centre
    z = poses[..., :3, 2]
    lateral = offset - np.sum(offset * z, axis=-1, keepdims=True) * z
    return np.maximum(0.0, 1.0 - np.linalg.norm(lateral, axis=-1)
                      / (0.5 * float(np.max(surface.extents))))


def _depth_score(poses: np.ndarray, surface: trimesh.Trimesh, depth: float) -> np.ndarray:
    """1 when the TCP sits `depth` past the object's near side along the approach (the
    pads on, with room for an approach that stops short); 0 three centimetres off it."""
    z, c = poses[..., :3, 2], poses[..., :3, 3]
    vertices = surface.vertices
    near = np.max(-(vertices @ z.reshape(-1, 3).T), axis=0).reshape(z.shape[:2]) \
        + np.sum(c * z, axis=-1)
    return np.maximum(0.0, 1.0 - np.abs(near - depth) / 0.03)


def _wrist_score(poses: np.ndarray, robot_tcp: np.ndarray | None) -> np.ndarray:
    """wrist_scores of each grasp (K, A) from `robot_tcp` (none: every grasp scores 1)."""
    if robot_tcp is None:
        return np.ones(poses.shape[:2])
    return wrist_scores(poses[..., :3, :3], robot_tcp)


def _judge(poses: np.ndarray, widths: np.ndarray, inside: Occupancy,
           hand_points: np.ndarray, hand_radius: float, params: GraspGenParams,
           ) -> tuple[np.ndarray, np.ndarray]:
    """Per pose (K, A): valid (the open hand off the object and off the person's hand)
    and the clearance (m) to the person's hand."""
    shape = poses.shape[:2]
    valid, clearance = np.zeros(shape, bool), np.zeros(shape)
    for k in range(shape[0]):
        valid[k], clearance[k] = _judge_pair(poses[k], float(widths[k]), inside,
                                             hand_points, hand_radius, params)
    return valid, clearance


def _judge_pair(poses: np.ndarray, width: float, inside: Occupancy,
                hand_points: np.ndarray, hand_radius: float, params: GraspGenParams,
                ) -> tuple[np.ndarray, np.ndarray]:
    open_width = min(FRANKA_HAND.max_width, width + 0.03)
    fine, coarse = _gripper_points(open_width, 0.008), _gripper_points(open_width, 0.02)
    n = len(poses)
    near = _placed(poses, fine)
    off_object = inside.distance(near.reshape(-1, 3)).reshape(n, -1).min(axis=1) \
        > params.object_margin
    if len(hand_points):
        far = _placed(poses, coarse).reshape(-1, 3)
        squared = (np.sum(far**2, axis=1)[:, None] - 2.0 * far @ hand_points.T
                   + np.sum(hand_points**2, axis=1)[None])
        nearest = np.sqrt(np.maximum(squared.min(axis=1), 0.0)).reshape(n, -1)
        clearance = nearest.min(axis=1) - hand_radius
    else:
        clearance = np.full(n, np.inf)
    return off_object & (clearance >= params.hand_clearance), clearance


def _placed(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """`points` (N, 3) of the TCP frame at each of `poses` (P, 4, 4): (P, N, 3)."""
    return points @ poses[:, :3, :3].transpose(0, 2, 1) + poses[:, None, :3, 3]


def _gripper_points(open_width: float, spacing: float) -> np.ndarray:
    """Points on the open Franka Hand's fingers and body, in the TCP frame."""
    boxes = [((0.0, s * (0.5 * open_width + FINGER_HALF[1]), FINGER_Z), FINGER_HALF)
             for s in (1.0, -1.0)] + [BODY]
    return np.concatenate([_box_points(np.array(c), np.array(h), spacing)
                           for c, h in boxes])


def _box_points(centre: np.ndarray, half: np.ndarray, spacing: float) -> np.ndarray:
    """Points on a box's surface, at most `spacing` apart along each edge."""
    axes = [np.linspace(-h, h, max(2, math.ceil(2 * h / spacing) + 1)) for h in half]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    on_face = np.any(np.isclose(np.abs(grid), half), axis=1)
    return grid[on_face] + centre


class Occupancy:
    """The object's inside as voxels (a ray's crossings counted per column), and the
    signed distance (m, negative inside) to its surface, both to within a voxel."""

    def __init__(self, surface: trimesh.Trimesh, pitch: float) -> None:
        margin = 0.03
        self.origin = surface.bounds[0] - margin
        self.pitch = pitch
        shape = np.ceil((surface.extents + 2 * margin) / pitch).astype(int) + 1
        centres = [self.origin[k] + pitch * np.arange(shape[k]) for k in range(3)]
        self.inside = _voxelize(surface, centres)
        from scipy import ndimage

        outside_d = ndimage.distance_transform_edt(~self.inside) * pitch
        inside_d = ndimage.distance_transform_edt(self.inside) * pitch
        self.sdf = np.where(self.inside, -inside_d, outside_d)
        self.shape = shape

    def _index(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        idx = np.rint((points - self.origin) / self.pitch).astype(int)
        within = np.all((idx >= 0) & (idx < self.shape), axis=1)
        return np.clip(idx, 0, self.shape - 1), within

    def contains(self, points: np.ndarray) -> np.ndarray:
        idx, within = self._index(points)
        return within & self.inside[idx[:, 0], idx[:, 1], idx[:, 2]]

    def distance(self, points: np.ndarray) -> np.ndarray:
        idx, within = self._index(points)
        return np.where(within, self.sdf[idx[:, 0], idx[:, 1], idx[:, 2]], np.inf)


def _voxelize(surface: trimesh.Trimesh, centres: list[np.ndarray]) -> np.ndarray:
    """Inside voxels: per (x, y) column, the voxel centres with an odd number of the
    surface's crossings above them. The columns are nudged off the voxel grid by an
    irrational step so that none runs exactly along an edge of the surface."""
    xs, ys, zs = centres
    nudge = 1.3e-6 * math.pi
    gx, gy = np.meshgrid(xs + nudge, ys + nudge * math.e, indexing="ij")
    origins = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, zs[0] - 1.0)], axis=1)
    t = ray_hits(origins, np.tile([0.0, 0.0, 1.0], (len(origins), 1)), surface.triangles)
    crossings = np.sort(t + zs[0] - 1.0, axis=1)  # inf (no crossing) sorts last
    below = np.zeros((len(origins), len(zs)), dtype=int)
    for k in range(crossings.shape[1]):
        if not np.isfinite(crossings[:, k]).any():
            break
        below += crossings[:, k, None] < zs[None, :]
    return (below % 2 == 1).reshape(len(xs), len(ys), len(zs))


def first_hits(origins: np.ndarray, directions: np.ndarray, triangles: np.ndarray,
               ) -> tuple[np.ndarray, np.ndarray]:
    """Each ray's nearest hit: its distance (inf: none) and the face it hits."""
    t = ray_hits(origins, directions, triangles)
    face = np.argmin(t, axis=1)
    return t[np.arange(len(t)), face], face


def ray_hits(origins: np.ndarray, directions: np.ndarray, triangles: np.ndarray,
             chunk: int = 512) -> np.ndarray:
    """Distances (R, F) along each unit ray to each triangle (inf: missed): Moller and
    Trumbore's test, per component on (rays, faces) arrays, in chunks of rays."""
    v0 = triangles[:, 0]
    e1, e2 = triangles[:, 1] - v0, triangles[:, 2] - v0
    out = np.full((len(origins), len(triangles)), np.inf)
    for start in range(0, len(origins), chunk):
        o = origins[start:start + chunk]
        d = directions[start:start + chunk]
        dx, dy, dz = (d[:, k, None] for k in range(3))
        px = dy * e2[:, 2] - dz * e2[:, 1]
        py = dz * e2[:, 0] - dx * e2[:, 2]
        pz = dx * e2[:, 1] - dy * e2[:, 0]
        det = px * e1[:, 0] + py * e1[:, 1] + pz * e1[:, 2]
        safe = np.abs(det) > 1e-12
        inv = np.where(safe, 1.0 / np.where(safe, det, 1.0), 0.0)
        sx, sy, sz = (o[:, k, None] - v0[:, k] for k in range(3))
        u = (sx * px + sy * py + sz * pz) * inv
        qx = sy * e1[:, 2] - sz * e1[:, 1]
        qy = sz * e1[:, 0] - sx * e1[:, 2]
        qz = sx * e1[:, 1] - sy * e1[:, 0]
        v = (dx * qx + dy * qy + dz * qz) * inv
        t = (qx * e2[:, 0] + qy * e2[:, 1] + qz * e2[:, 2]) * inv
        hit = safe & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6)
        out[start:start + chunk] = np.where(hit, t, np.inf)
    return out
