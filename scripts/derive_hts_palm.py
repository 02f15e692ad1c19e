#!/usr/bin/env python3
"""Derive the HTS palm model's constants (services/headset_bridge/hts.py) from Meta's hand
skeleton, and measure how far the HTS palm is from the true OpenXR palm.

The skeleton: the Meta Quest hand poses that the WebXR emulator iwer ships
(node_modules/iwer/lib/device/configs/hand/*.js, read with node as JSON): per pose, the 25
WebXR joints' 4x4 transforms (column-major; right-handed, y up, -z forward) of a left
hand; iwer makes the right hand by mirroring x, and so does this script. WebXR joint i is
OpenXR joint i + 1; its axes: +y out of the back of the hand, +z toward the wrist.

The true palm (OpenXR joint 0): the midpoint of the middle metacarpal (11) and middle
proximal (12) joints, with the bridge's axes made from the metacarpal's: x = -z_j,
y = x_j, z = -y_j (x toward the fingertips, z out of the palm).

The constants: the palm in the landmark frame (hts.landmark_frame) of each pose a person
holding an object uses (FIT_POSES), as a right hand (a left hand's, mirrored): the
rotation is their mean, the position (in wrist-to-middle-knuckle lengths) the centre of
the smallest ball around them, so that the worst pose is off as little as can be.

The errors go through the whole HTS path: the skeleton sent as the app would
(hts.encode_hts, its rounding included), parsed, turned into a HandFrame.

    .venv/bin/python scripts/derive_hts_palm.py
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from services.headset_bridge import hts  # noqa: E402
from shared.geometry import make_pose, matrix_to_quat, rotation_angle  # noqa: E402
from shared.headset import (  # noqa: E402
    N_JOINTS,
    PALM,
    WRIST,
    robot_to_unity_vector,
    unity_pose_to_matrix,
)

REPO_ROOT = Path(__file__).resolve().parent.parent
IWER_HAND_DIR = REPO_ROOT / "node_modules" / "iwer" / "lib" / "device" / "configs" / "hand"
FIT_POSES = ("relaxed", "pinch", "point")  # open, relaxed and grasping hands
REQUIREMENT_MM, REQUIREMENT_DEG = 2.0, 2.0

WEBXR_JOINTS = (
    "wrist",
    "thumb-metacarpal", "thumb-phalanx-proximal", "thumb-phalanx-distal", "thumb-tip",
    *(f"{finger}-{part}" for finger in ("index-finger", "middle-finger", "ring-finger",
                                         "pinky-finger")
      for part in ("metacarpal", "phalanx-proximal", "phalanx-intermediate",
                   "phalanx-distal", "tip")),
)
# A WebXR vector in robot axes: (x, y, z) -> (-z, -x, y).
WEBXR_TO_ROBOT = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
WEBXR_MIRROR_X = np.diag([-1.0, 1.0, 1.0, 1.0])  # iwer's left -> right hand
# Every pose object the config files export, as {pose: {joint: offsetMatrix}}.
_NODE_READER = """
import { readdirSync } from 'node:fs';
import { join } from 'node:path';
import { pathToFileURL } from 'node:url';
const dir = process.argv[1];
const out = {};
for (const file of readdirSync(dir).filter((f) => f.endsWith('.js')).sort()) {
  const module = await import(pathToFileURL(join(dir, file)).href);
  for (const pose of Object.values(module)) {
    if (pose && pose.jointTransforms) {
      out[file.slice(0, -3)] = Object.fromEntries(Object.entries(pose.jointTransforms)
        .map(([joint, t]) => [joint, t.offsetMatrix]));
    }
  }
}
process.stdout.write(JSON.stringify(out));
"""


# --- the skeleton ------------------------------------------------------------------------

def iwer_missing() -> str | None:
    """Why the iwer skeleton cannot be read here, or None when it can."""
    if shutil.which("node") is None:
        return "node is not installed"
    if not IWER_HAND_DIR.is_dir():
        return f"iwer's hand poses are not installed ({IWER_HAND_DIR.relative_to(REPO_ROOT)}"\
               "; scripts/setup runs npm ci)"
    return None


def load_iwer_poses() -> dict[str, np.ndarray]:
    """{pose name: (25, 4, 4) WebXR joint transforms of iwer's left hand}."""
    done = subprocess.run(["node", "--input-type=module", "-e", _NODE_READER,
                           str(IWER_HAND_DIR)], capture_output=True, text=True, check=True,
                          timeout=30)
    poses = {}
    for name, joints in json.loads(done.stdout).items():
        if set(joints) != set(WEBXR_JOINTS):
            raise ValueError(f"iwer pose {name}: unexpected joints {sorted(joints)}")
        poses[name] = np.array([np.reshape(joints[j], (4, 4)).T for j in WEBXR_JOINTS])
    return poses


def skeleton(webxr_left: np.ndarray, hand: str) -> np.ndarray:
    """(26, 4, 4) OpenXR joints in robot axes (each joint's own axes as columns), the palm
    (0) the true OpenXR palm in the bridge's axes."""
    joints = np.repeat(np.eye(4)[None], N_JOINTS, axis=0)
    for i, m in enumerate(webxr_left):
        if hand == "right":
            m = WEBXR_MIRROR_X @ m @ WEBXR_MIRROR_X
        joints[i + 1] = make_pose(WEBXR_TO_ROBOT @ m[:3, 3], WEBXR_TO_ROBOT @ m[:3, :3])
    metacarpal, proximal = joints[11], joints[12]
    x_j, y_j, z_j = metacarpal[:3, :3].T
    joints[0] = make_pose(0.5 * (metacarpal[:3, 3] + proximal[:3, 3]),
                          np.column_stack([-z_j, x_j, -y_j]))
    return joints


def unity_wrist(joints: np.ndarray) -> np.ndarray:
    """The wrist as a Unity app reads it from OpenXR (z flipped): its local axes are
    x_j, y_j (back of the hand) and -z_j (toward the fingers), in Unity coordinates."""
    x_j, y_j, z_j = joints[WRIST, :3, :3].T
    axes = np.column_stack([robot_to_unity_vector(v) for v in (x_j, y_j, -z_j)])
    return np.concatenate([robot_to_unity_vector(joints[WRIST, :3, 3]),
                           matrix_to_quat(axes)])


def hts_packet(joints: np.ndarray, hand: str, **header) -> bytes:
    """The skeleton as the app would send it (one UDP datagram)."""
    world = np.array([robot_to_unity_vector(p) for p in joints[:, :3, 3]])
    return hts.encode_hts(hand, unity_wrist(joints), world, **header)


# --- the fit -----------------------------------------------------------------------------

def palm_in_landmark_frame(joints: np.ndarray, hand: str) -> tuple[np.ndarray, np.ndarray]:
    """The true palm in the landmark frame, as a right hand: (position / length, rotation)."""
    frame, length = hts.landmark_frame(joints[:, :3, 3], hand)
    local = np.linalg.inv(frame) @ joints[0]
    offset, rotation = local[:3, 3] / length, local[:3, :3]
    if hand == "left":
        mirror = np.diag([1.0, -1.0, 1.0])
        offset, rotation = mirror @ offset, mirror @ rotation @ mirror
    return offset, rotation


def mean_rotation(rotations: list[np.ndarray]) -> np.ndarray:
    """The rotation nearest to the mean of the matrices (chordal mean)."""
    u, _, vt = np.linalg.svd(np.sum(rotations, axis=0))
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt


def minimax_centre(points: np.ndarray, steps: int = 20000) -> np.ndarray:
    """The centre of the smallest ball around the points (Badoiu-Clarkson: step toward the
    farthest point by 1/(k+1); within radius/sqrt(steps) of the true centre)."""
    centre = points[0].astype(float)
    for k in range(1, steps):
        far = points[np.argmax(np.linalg.norm(points - centre, axis=1))]
        centre += (far - centre) / (k + 1)
    return centre


def fit(poses: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(PALM_OFFSET_RIGHT, PALM_ROTATION_RIGHT as a quaternion) from the FIT_POSES."""
    samples = [palm_in_landmark_frame(skeleton(poses[name], hand), hand)
               for name in FIT_POSES for hand in ("left", "right")]
    offset = minimax_centre(np.array([o for o, _ in samples]))
    return offset, matrix_to_quat(mean_rotation([r for _, r in samples]))


# --- the errors --------------------------------------------------------------------------

def hts_palm_error(joints: np.ndarray, hand: str) -> tuple[float, float]:
    """(mm, deg) between the palm HTS gives (sent, parsed, converted) and the true palm."""
    (parsed,) = hts.parse_datagram(hts_packet(joints, hand))
    frame = hts.hts_to_hand_frame(parsed, seq=0, t=0.0, anchor_unity=[0, 0, 0, 0, 0, 0, 1])
    palm = unity_pose_to_matrix(frame.joints[PALM])
    position_mm = 1000.0 * float(np.linalg.norm(palm[:3, 3] - joints[0, :3, 3]))
    angle_deg = float(np.degrees(rotation_angle(joints[0, :3, :3].T @ palm[:3, :3])))
    return position_mm, angle_deg


def error_table(poses: dict[str, np.ndarray]) -> list[tuple[str, str, float, float]]:
    return [(name, hand, *hts_palm_error(skeleton(poses[name], hand), hand))
            for name in poses for hand in ("left", "right")]


def main() -> int:
    missing = iwer_missing()
    if missing:
        print(f"cannot read the skeleton: {missing}", file=sys.stderr)
        return 1
    poses = load_iwer_poses()
    offset, quat = fit(poses)
    print(f"iwer poses: {', '.join(poses)}; fitted on {', '.join(FIT_POSES)}")
    print(f"PALM_OFFSET_RIGHT = np.array([{', '.join(f'{v:.6g}' for v in offset)}])")
    print(f"PALM_ROTATION_RIGHT = np.array([{', '.join(f'{v:.6g}' for v in quat)}])")
    committed = np.allclose(offset, hts.PALM_OFFSET_RIGHT, atol=1e-5) and \
        np.allclose(quat, hts.PALM_ROTATION_RIGHT, atol=1e-5)
    print(f"hts.py holds {'these' if committed else 'OTHER'} constants; errors with hts.py's:")
    print(f"{'pose':10} {'hand':6} {'mm':>6} {'deg':>6}")
    for name, hand, mm, deg in error_table(poses):
        ok = mm <= REQUIREMENT_MM and deg <= REQUIREMENT_DEG
        print(f"{name:10} {hand:6} {mm:6.2f} {deg:6.2f}  {'ok' if ok else 'MISSES'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
