"""The odometry prior of localisation: a planar Kalman filter over the camera's map pose (docs/localisation.md).

Registration alone trusts every accepted ICP result fully, so its errors (a map that is itself a
centimetre off, a corridor that aliases) become the pose, and chain from frame to frame. Here the
pose is estimated as odometry's prediction corrected by the registration in proportion to their
information (Thrun, Burgard & Fox, *Probabilistic Robotics* §3.2, the Kalman filter; §5.4 the
odometry motion model): odometry's uncertainty grows with the distance driven and the angle turned
since the last registration, the registration's is the point-to-plane information matrix
(:func:`services.fusion.localisation.jacobian`) at an effective accuracy. Perfect odometry that
was just registered then moves little; a registration far outside what both allow is rejected by
its Mahalanobis distance (a chi-square gate) instead of a fixed jump bound.

Errors are planar, ``(yaw, x, y)``: radians, then metres in the map frame, the rotation about the
camera's own position (so a yaw error does not move the camera; driving on with it does).
"""

from __future__ import annotations

import numpy as np

from common.geometry import make_pose, matrix_yaw, wrap_angle, yaw_matrix


def planar_delta(T_from: np.ndarray, T_to: np.ndarray) -> np.ndarray:
    """The planar error (3,) ``(yaw, x, y)`` that takes camera pose ``T_from`` (4, 4) to ``T_to``
    (4, 4): the heading change about ``T_from``'s position, then the position change (map frame)."""
    T_from, T_to = np.asarray(T_from, dtype=np.float64), np.asarray(T_to, dtype=np.float64)
    if T_from.shape != (4, 4) or T_to.shape != (4, 4):
        raise ValueError(f"planar_delta: expected two (4, 4) poses, got {T_from.shape} and {T_to.shape}")
    yaw = float(wrap_angle(matrix_yaw(T_to[:3, :3] @ T_from[:3, :3].T)))
    return np.array([yaw, *(T_to[:2, 3] - T_from[:2, 3])])


def apply_delta(T: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Camera pose ``T`` (4, 4) moved by the planar error ``delta`` (3,) (:func:`planar_delta`):
    turned about its own position by ``delta[0]`` radians, then shifted by ``delta[1:]`` metres."""
    T, delta = np.asarray(T, dtype=np.float64), np.asarray(delta, dtype=np.float64)
    if T.shape != (4, 4) or delta.shape != (3,):
        raise ValueError(f"apply_delta: expected a (4, 4) pose and a (3,) delta, got {T.shape} and {delta.shape}")
    return make_pose(yaw_matrix(float(delta[0])) @ T[:3, :3], T[:3, 3] + np.array([delta[1], delta[2], 0.0]))


def propagate(covariance: np.ndarray, displacement_m: np.ndarray, process_sigma: np.ndarray) -> np.ndarray:
    """The error covariance (3, 3) after the camera moved by ``displacement_m`` (2,) (map frame,
    metres) with odometry adding independent errors of ``process_sigma`` (3,) (yaw radians, x and
    y metres, 1σ): a heading error swings the new position by its lever (``z × d``)."""
    covariance, displacement_m = np.asarray(covariance, np.float64), np.asarray(displacement_m, np.float64)
    if covariance.shape != (3, 3) or displacement_m.shape != (2,) or np.shape(process_sigma) != (3,):
        raise ValueError(f"propagate: expected (3, 3), (2,), (3,), got {covariance.shape}, {displacement_m.shape}, "
                         f"{np.shape(process_sigma)}")
    lever = np.array([[1.0, 0.0, 0.0], [-displacement_m[1], 1.0, 0.0], [displacement_m[0], 0.0, 1.0]])
    return lever @ covariance @ lever.T + np.diag(np.square(process_sigma))


def constrained_directions(information: np.ndarray, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (K,) and eigenvectors (3, K) of the registration's ``information`` (3, 3) that
    reach ``floor``: the directions the correspondences pin down."""
    values, vectors = np.linalg.eigh(np.asarray(information, dtype=np.float64))
    keep = values >= floor
    return values[keep], vectors[:, keep]


def mahalanobis_sq(covariance: np.ndarray, information: np.ndarray, delta: np.ndarray, floor: float) -> float:
    """Squared Mahalanobis distance of the registration's error ``delta`` (3,) from the prediction:
    along the directions ``information`` (3, 3) constrains (eigenvalue ≥ ``floor``), under the
    prediction's ``covariance`` (3, 3) plus the registration's own. 0 when it constrains nothing."""
    values, vectors = constrained_directions(information, floor)
    if not len(values):
        return 0.0
    innovation = vectors.T @ delta
    spread = vectors.T @ covariance @ vectors + np.diag(1.0 / values)
    return float(innovation @ np.linalg.solve(spread, innovation))


def fuse(covariance: np.ndarray, information: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Kalman update of a prediction with error covariance ``covariance`` (3, 3) by a
    registration that moved it by ``delta`` (3,) with ``information`` (3, 3) (either may be
    singular): the fused error (3,) and its covariance (3, 3). In information form,
    ``(P⁻¹ + H)⁻¹ H δ``, written ``(I + P H)⁻¹ P H δ`` so that an exact prediction (P = 0) stays put."""
    covariance, information = np.asarray(covariance, np.float64), np.asarray(information, np.float64)
    blend = np.linalg.inv(np.eye(3) + covariance @ information)
    fused = blend @ covariance @ information @ np.asarray(delta, np.float64)
    posterior = blend @ covariance
    return fused, (posterior + posterior.T) / 2
