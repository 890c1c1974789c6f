"""How far the camera poses the pipeline used are from the truth (docs/metrics.md: ATE, ARE).

Scored per view, on the frame fusion registered last in it: its pose as fused (the localisation
correction's ``T_map_cam``) and its raw odometry pose (``T_odom_cam``) against the true pose the
simulated base logged for that frame (the backend's truth log, written outside the bus). No
alignment: the start pose is known, so both frames begin at the truth.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from common.geometry import rotation_angle_deg
from common.messages import LocalisationCorrection


def read_truth(path: Path | str) -> list[tuple[np.ndarray, np.ndarray]]:
    """(T_odom_cam, T_true_cam) of every frame the simulated base logged, in capture order."""
    entries = []
    for line in Path(path).read_text().splitlines():
        if line.strip():
            record = json.loads(line)
            entries.append((np.array(record["T_odom_cam"]).reshape(4, 4), np.array(record["T_true_cam"]).reshape(4, 4)))
    return entries


def logged_index(odometry: np.ndarray, T_odom_cam: np.ndarray) -> int | None:
    """Which entry of the truth log's odometry poses (N, 4, 4) is ``T_odom_cam`` (the log holds
    it verbatim), None when none is."""
    if not len(odometry):
        return None
    gap = np.abs(odometry - T_odom_cam).reshape(len(odometry), -1).max(axis=1)
    index = int(np.argmin(gap))
    return index if gap[index] <= 1e-6 else None


def trajectory_errors(truth: list[tuple[np.ndarray, np.ndarray]],
                      corrections: list[LocalisationCorrection]) -> dict[str, float | int | None]:
    """``ATE_m``/``ARE_deg`` (RMS position/rotation error of the fused view poses) and
    ``ATE_odometry_m``/``ARE_odometry_deg`` (the same of raw odometry), over the views whose
    frame is in the truth log (matched by its odometry pose, which the log holds verbatim)."""
    if not truth or not corrections:
        return {"ATE_m": None, "ATE_odometry_m": None, "ARE_deg": None, "ARE_odometry_deg": None, "ATE_views": 0}
    odometry = np.array([entry[0] for entry in truth])
    fused_t, odom_t, fused_r, odom_r = [], [], [], []
    for correction in corrections:
        index = logged_index(odometry, correction.T_odom_cam)
        if index is None:
            continue
        true = truth[index][1]
        fused_t.append(np.linalg.norm(correction.T_map_cam[:3, 3] - true[:3, 3]))
        odom_t.append(np.linalg.norm(correction.T_odom_cam[:3, 3] - true[:3, 3]))
        fused_r.append(rotation_angle_deg(correction.T_map_cam, true))
        odom_r.append(rotation_angle_deg(correction.T_odom_cam, true))
    if not fused_t:
        return {"ATE_m": None, "ATE_odometry_m": None, "ARE_deg": None, "ARE_odometry_deg": None, "ATE_views": 0}

    def rms(values: list[float]) -> float:
        return float(np.sqrt(np.mean(np.square(values))))

    return {"ATE_m": rms(fused_t), "ATE_odometry_m": rms(odom_t), "ARE_deg": rms(fused_r),
            "ARE_odometry_deg": rms(odom_r), "ATE_views": len(fused_t)}
