"""The calibration store: one anchor per robot and headset client, in a JSON file.

A calibration holds only while the headset keeps the frame it was made in; the store is
written to a temporary file and renamed, so that a reader never sees half a file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from services.headset_bridge.calibration import METHODS, AnchorFit, CalibrationError
from shared.files import write_atomically
from shared.geometry import make_pose, matrix_to_pose, quat_to_matrix

STORE_VERSION = 1


def calibration_key(robot: str, client: str) -> str:
    """The store's key: a robot ("fr3") and a headset client ("webxr"), since each client
    has its own headset frame."""
    return f"{robot}/{client}"


@dataclass(frozen=True, eq=False)
class StoredCalibration:
    """A calibration as stored: its key, the fit, the method and when it was made. It holds
    only while the headset keeps the frame it was made in."""

    key: str
    fit: AnchorFit
    method: str
    created: datetime


def save_calibration(path, key: str, fit: AnchorFit, method: str, created: datetime) -> None:
    """Store `fit` under `key` in the JSON file at `path`, keeping the other keys; written
    to a temporary file and renamed, so a reader never sees half a file."""
    path = Path(path)
    if method not in METHODS:
        raise CalibrationError(f"method {method!r}: one of {', '.join(METHODS)}")
    if created.tzinfo is None:
        raise CalibrationError("created: give a timezone-aware time")
    store = _read_store(path) if path.exists() else _empty_store()
    store["calibrations"][key] = {
        "anchor": [float(x) for x in matrix_to_pose(fit.anchor)],
        "residuals_m": [float(x) for x in fit.residuals],
        "rms_m": fit.rms_m, "max_m": fit.max_m,
        "method": method, "created": created.isoformat(),
    }
    write_atomically(path, json.dumps(store, indent=2) + "\n")


def load_calibration(path, key: str) -> StoredCalibration | None:
    """The calibration stored under `key`; None if the file or the key is not there."""
    path = Path(path)
    if not path.exists():
        return None
    entry = _read_store(path)["calibrations"].get(key)
    return None if entry is None else _entry(path, key, entry)


def _empty_store() -> dict:
    return {"version": STORE_VERSION,
            "about": "anchor: the robot base's pose in the headset frame, robot axes "
                     "(position m, quaternion x y z w)",
            "calibrations": {}}


def _read_store(path: Path) -> dict:
    try:
        store = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"{path}: not a readable JSON file ({exc})") from None
    if not isinstance(store, dict) or store.get("version") != STORE_VERSION \
            or not isinstance(store.get("calibrations"), dict):
        raise CalibrationError(f"{path}: not a calibration store (expected version "
                               f"{STORE_VERSION} and a 'calibrations' map)")
    return store


def _entry(path: Path, key: str, entry) -> StoredCalibration:
    where = f"{path}: calibration {key!r}"
    if not isinstance(entry, dict):
        raise CalibrationError(f"{where}: expected a map")
    anchor, residuals = _numbers(entry.get("anchor")), _numbers(entry.get("residuals_m"))
    if anchor is None or len(anchor) != 7:
        raise CalibrationError(f"{where}: anchor: expected 7 finite numbers "
                               "(position, quaternion x y z w)")
    if abs(float(np.linalg.norm(anchor[3:])) - 1.0) > 0.01:
        raise CalibrationError(f"{where}: anchor: quaternion norm "
                               f"{np.linalg.norm(anchor[3:]):.4g}, expected 1")
    if residuals is None or len(residuals) < 3 or (residuals < 0).any():
        raise CalibrationError(f"{where}: residuals_m: expected 3 or more distances")
    if entry.get("method") not in METHODS:
        raise CalibrationError(f"{where}: method {entry.get('method')!r}, expected one of "
                               f"{', '.join(METHODS)}")
    try:
        created = datetime.fromisoformat(entry["created"])
    except (KeyError, TypeError, ValueError):
        raise CalibrationError(f"{where}: created: expected an ISO 8601 time") from None
    fit = AnchorFit(make_pose(anchor[:3], quat_to_matrix(anchor[3:])), residuals,
                    float(np.sqrt(np.mean(residuals ** 2))), float(residuals.max()))
    return StoredCalibration(key, fit, entry["method"], created)


def _numbers(v) -> np.ndarray | None:
    if not isinstance(v, list) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in v):
        return None
    a = np.array(v, dtype=float)
    return a if np.isfinite(a).all() else None
