"""How the recording draws what it records: the rows of each buffer turned into Rerun
columns in one call (`*_columns`, for `send_columns`), the springs coloured by force (on
the scale of `Scale`), the ghost gripper of the grasp preview, the object and the mark of
a failing moment."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import rerun as rr

from shared.geometry import matrix_to_quat
from shared.params import Profile

# OpenXR hand bones, as one line strip per digit: the thumb from the wrist (joint 1) to
# its tip, each finger from the wrist through its metacarpal to its tip.
_DIGITS = [[1, 2, 3, 4, 5]] + [[1, *range(base, base + 5)] for base in (6, 11, 16, 21)]
_PAIR_COLOURS = [[230, 60, 60], [60, 110, 230], [240, 170, 40]]


@dataclass(frozen=True)
class Scale:
    """What the scene's colours and threshold lines are drawn against."""

    spring_force_max: float  # N: a spring this strong is drawn fully red
    activate_speed: float  # m/s, the gripper module's |v_h| threshold
    activate_distance: float  # m
    close_distance: float  # m
    repulsor_sigmas: tuple[float, ...]  # m, the spheres drawn at their peak-force radius
    contact_torque: float = 0.0  # Nm, the module's "something presses" (0: not told)

    @staticmethod
    def from_profile(profile: Profile) -> Scale:
        c, g = profile.controller, profile.gripper
        return Scale(c.spring_main.fmax + c.spring_snap.fmax, g.activate_speed,
                     g.activate_distance, g.close_distance,
                     tuple(r.sigma for r in c.repulsors)
                     + (c.hand_repulsors.sigma,) * c.hand_repulsors.count, g.contact_torque)


def force_colours(forces: np.ndarray, full: float) -> np.ndarray:
    """RGB (n, 3) uint8 from green (no force) to red (`full` N or more)."""
    s = np.clip(np.asarray(forces, dtype=float) / max(full, 1e-9), 0.0, 1.0)[:, None]
    return (np.array([40, 200, 60]) * (1 - s) + np.array([230, 30, 30]) * s).astype(np.uint8)


def ghost_gripper() -> list[np.ndarray]:
    """Line strips of an open Franka Hand in its TCP frame (z toward the fingertips,
    fingers along y): what the headset shows as the grasp preview."""
    half, depth, back = 0.04, 0.05, 0.065
    fingers = np.array([[0, -half, 0], [0, -half, -depth], [0, half, -depth], [0, half, 0]])
    return [fingers, np.array([[0, 0, -depth], [0, 0, -back]]),
            np.array([[-0.01, -0.1, -back], [-0.01, 0.1, -back], [0.01, 0.1, -back],
                      [0.01, -0.1, -back], [-0.01, -0.1, -back]])]


def springs_columns(rows: list, full: float) -> rr.ComponentColumnList:
    """Each spring as an arrow from its gripper point to its target point, coloured by
    the force it pulls with (red at `full` N)."""
    origins = np.concatenate([o for o, _, _ in rows])
    vectors = np.concatenate([v for _, v, _ in rows])
    forces = np.concatenate([f for _, _, f in rows])
    colours = force_colours(np.sqrt((forces * forces).sum(axis=1)), full)
    return rr.Arrows3D.columns(origins=origins, vectors=vectors, colors=colours).partition(
        [3] * len(rows))


def scalar_columns(rows: list) -> rr.ComponentColumnList:
    values = np.array(rows, dtype=float)
    return rr.Scalars.columns(scalars=values)


def points_columns(rows: list) -> rr.ComponentColumnList:
    return rr.Points3D.columns(positions=np.concatenate(rows)).partition([3] * len(rows))


def joint_builder(joint) -> Callable[[list], rr.ComponentColumnList]:
    return lambda values: joint.compute_transform_columns(values, clamp=False)


def norm_columns(rows: list) -> rr.ComponentColumnList:
    v = np.array(rows)
    return rr.Scalars.columns(scalars=np.sqrt((v * v).sum(axis=-1)))


def total_norm_columns(rows: list) -> rr.ComponentColumnList:
    totals = [float(np.sqrt((v * v).sum(axis=-1)).sum()) for v in rows]
    return rr.Scalars.columns(scalars=np.array(totals))


def spheres_columns(rows: list) -> rr.ComponentColumnList:
    lengths = [len(centres) for centres, _ in rows]
    centres = np.concatenate([c for c, _ in rows]) if sum(lengths) else np.zeros((0, 3))
    radii = np.concatenate([r for _, r in rows]) if sum(lengths) else np.zeros(0)
    return rr.Ellipsoids3D.columns(
        centers=centres, half_sizes=np.repeat(radii[:, None], 3, axis=1)).partition(lengths)


def transform_columns(rows: list) -> rr.ComponentColumnList:
    poses = np.array(rows)
    return rr.Transform3D.columns(translation=poses[:, :3], quaternion=poses[:, 3:])


def skeleton_points(rows: list) -> rr.ComponentColumnList:
    pts = np.concatenate([p for p, _ in rows])
    valid = np.concatenate([v for _, v in rows]) > 0.5
    colours = np.where(valid[:, None], [250, 210, 160], [120, 120, 120]).astype(np.uint8)
    return rr.Points3D.columns(positions=pts, colors=colours).partition([26] * len(rows))


def skeleton_bones(rows: list) -> rr.ComponentColumnList:
    strips = [p[digit] for p, _ in rows for digit in _DIGITS]
    return rr.LineStrips3D.columns(strips=strips).partition([len(_DIGITS)] * len(rows))


# What does not change from row to row, logged once (static) for each entity drawn with
# the builders above: a row then carries only what moves (about a third of the bytes).
def pair_points_look() -> rr.Points3D:
    return rr.Points3D.from_fields(colors=np.array(_PAIR_COLOURS, dtype=np.uint8), radii=0.008)


def springs_look() -> rr.Arrows3D:
    return rr.Arrows3D.from_fields(radii=0.003)


def spheres_look() -> rr.Ellipsoids3D:
    return rr.Ellipsoids3D.from_fields(colors=[255, 80, 80, 60],
                                       fill_mode="TransparentFillMajorWireframe")


def skeleton_points_look() -> rr.Points3D:
    return rr.Points3D.from_fields(radii=0.006)


def skeleton_bones_look() -> rr.LineStrips3D:
    return rr.LineStrips3D.from_fields(colors=[230, 190, 140], radii=0.003)


def object_box(obj) -> rr.Boxes3D:
    """A catalog object (shared.catalog) as the box that bounds it, in the palm's frame."""
    pose = obj.in_palm.matrix()
    if obj.shape == "box":
        half = obj.size
    elif obj.shape in ("capsule", "cylinder"):
        end = obj.size[1] + (obj.size[0] if obj.shape == "capsule" else 0.0)
        half = (obj.size[0], obj.size[0], end)
    else:  # a sphere or a mesh: its surface's bounds, about the object's frame
        bounds = obj.geometry().surface().bounds
        half = np.max(np.abs(bounds), axis=0)
    rot = rr.Quaternion(xyzw=matrix_to_quat(pose[:3, :3]))
    return rr.Boxes3D(centers=[pose[:3, 3]], half_sizes=[half], quaternions=[rot],
                      colors=[200, 150, 90], labels=[obj.name], fill_mode="solid")


def grasp_candidates(obj, considered: list[tuple[np.ndarray, float]],
                     chosen: int = 0) -> rr.Arrows3D:
    """A generated grasp's candidates in the palm's frame: each an arrow 4 cm long ending
    at its TCP along its approach; the chosen green, the rest grey, the better (as
    offered) the bluer."""
    in_palm = obj.in_palm.matrix()
    poses = [in_palm @ pose for pose, _ in considered]
    vectors = np.array([0.04 * p[:3, 2] for p in poses])
    tips = np.array([p[:3, 3] for p in poses])
    scores = np.array([score for _, score in considered])
    spread = max(float(scores.max() - scores.min()), 1e-9)
    colors = [[int(150 - 90 * k), int(150 - 30 * k), int(160 + 80 * k)]
              for k in (scores - scores.min()) / spread]
    radii, labels = [0.001] * len(poses), [""] * len(poses)
    colors[chosen], radii[chosen], labels[chosen] = [60, 200, 80], 0.002, "chosen"
    return rr.Arrows3D(origins=tips - vectors, vectors=vectors, colors=colors, radii=radii,
                       labels=labels)


def failure_marker(failure: str) -> rr.SeriesPoints:
    """How a failing moment shows on a plot: a red cross named by the failure."""
    return rr.SeriesPoints(colors=[230, 40, 40], markers="cross", marker_sizes=12.0,
                           names=f"failure ({failure})")
