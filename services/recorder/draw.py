"""How the recording draws what it records: the rows of each buffer turned into Rerun
columns in one call (`*_columns`, for `send_columns`), the springs coloured by force, and
the ghost gripper of the grasp preview."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import rerun as rr

# OpenXR hand bones: wrist to each finger's metacarpal, then along each finger.
_BONES = [(1, 2), (2, 3), (3, 4), (4, 5)] + [
    pair for base in (6, 11, 16, 21)
    for pair in [(1, base)] + [(base + i, base + i + 1) for i in range(4)]]
_PAIR_COLOURS = [[230, 60, 60], [60, 110, 230], [240, 170, 40]]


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
    return rr.Arrows3D.columns(origins=origins, vectors=vectors, colors=colours,
                               radii=np.full(len(origins), 0.003)).partition(
        [3] * len(rows))


def scalar_columns(rows: list) -> rr.ComponentColumnList:
    values = np.array(rows, dtype=float)
    return rr.Scalars.columns(scalars=values)


def points_columns(rows: list) -> rr.ComponentColumnList:
    pts = np.concatenate(rows)
    colours = np.tile(np.array(_PAIR_COLOURS, dtype=np.uint8), (len(rows), 1))
    return rr.Points3D.columns(positions=pts, colors=colours,
                               radii=np.full(len(pts), 0.008)).partition([3] * len(rows))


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
        centers=centres, half_sizes=np.repeat(radii[:, None], 3, axis=1),
        colors=np.tile([[255, 80, 80, 60]], (len(centres), 1)).astype(np.uint8),
        fill_mode=["TransparentFillMajorWireframe"] * len(centres)).partition(lengths)


def transform_columns(rows: list) -> rr.ComponentColumnList:
    poses = np.array(rows)
    return rr.Transform3D.columns(translation=poses[:, :3], quaternion=poses[:, 3:])


def skeleton_points(rows: list) -> rr.ComponentColumnList:
    pts = np.concatenate([p for p, _ in rows])
    valid = np.concatenate([v for _, v in rows]) > 0.5
    colours = np.where(valid[:, None], [250, 210, 160], [120, 120, 120]).astype(np.uint8)
    return rr.Points3D.columns(positions=pts, colors=colours,
                               radii=np.full(len(pts), 0.006)).partition([26] * len(rows))


def skeleton_bones(rows: list) -> rr.ComponentColumnList:
    strips = [np.array([p[a], p[b]]) for p, _ in rows for a, b in _BONES]
    return rr.LineStrips3D.columns(
        strips=strips, colors=np.tile([[230, 190, 140]], (len(strips), 1)).astype(np.uint8),
        radii=np.full(len(strips), 0.003)).partition([len(_BONES)] * len(rows))
