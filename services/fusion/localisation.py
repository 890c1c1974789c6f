"""Localisation: each frame registered against the fused map before it is integrated (docs/localisation.md).

Odometry drifts; the map must not. Fusion keeps a point map of what it integrated (voxel-thinned,
with normals) and registers every frame against it by point-to-plane ICP, coarse to fine,
starting from the odometry pose moved by the current correction. The
result is the map-to-odometry correction ``T_map_odom`` (planar for a ground robot: x, y, yaw),
which fusion applies to what it integrates and publishes for capture to apply to the planner's
goals. The ICP is our own (numpy and scipy's k-d tree: deterministic, so a restored checkpoint
continues exactly as the scan would have). A registration is rejected, and odometry with the previous correction kept, when it is
poor (low fitness, high residual), degenerate (the correspondences do not pin down every degree of
freedom: a bare wall lets the camera slide along it; judged by the smallest eigenvalue of the
point-to-plane information matrix), or when it would jump further than odometry can drift in a
view. Frame-to-model only: with one frame per view, consecutive frames are metres apart, so
frame-to-frame RGB-D odometry adds nothing the model does not give.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from common.geometry import is_rigid, make_pose, yaw_matrix
from common.map_frame import planar
from common.messages import RGBDFrame
from services.fusion.intake import IntakeConfig, camera_points


@dataclass
class LocalisationConfig:
    """Frame-to-map registration and when to trust it."""

    enabled: bool = True
    """Register frames (False: integrate at the odometry pose, the correction stays identity)."""
    planar: bool = True
    """Keep the correction planar (x, y, yaw): a ground robot's odometry drifts only there."""
    frame_columns: int = 160
    """Width of the pixel subsample a frame is registered with."""
    map_voxel_m: float = 0.04
    """Voxel size the map is thinned to, metres."""
    max_map_points: int = 400_000
    """Cap on the map's size, points (beyond it, the thinned map is cut)."""
    normal_radius_m: float = 0.12
    """Neighbourhood of a point's normal, metres."""
    voxel_sizes_m: tuple[float, ...] = (0.2, 0.1, 0.05, 0.03)
    """ICP scales, coarse to fine, metres."""
    max_correspondence_m: tuple[float, ...] = (0.6, 0.3, 0.12, 0.06)
    """Correspondence distance at each scale, metres."""
    iterations: tuple[int, ...] = (10, 8, 6, 4)
    """ICP iterations at each scale."""
    map_rejected: bool = True
    """Also add frames whose registration was rejected to the map (at their odometry pose)."""
    min_fitness: float = 0.4
    """Reject when fewer of the frame's points than this have a map correspondence."""
    max_rmse_m: float = 0.03
    """Reject when their RMS residual is larger, metres."""
    min_information: float = 0.005
    """Reject when the smallest eigenvalue of the per-point information matrix (rotation rows in
    metres at a 1 m lever) is below this: a direction the correspondences do not constrain."""
    max_jump_m: float = 0.1
    """Reject a correction that moves more than this from the last accepted one, metres, plus...
    (odometry cannot have drifted further since then)"""
    jump_per_m: float = 0.15
    """... this much per metre driven since (frame to frame: a lower bound of the path)."""
    max_jump_deg: float = 2.0
    """Reject a correction that turns more than this from the last accepted one, degrees, plus..."""
    jump_deg_per_m: float = 4.0
    """... this much per metre driven since..."""
    jump_per_turn: float = 0.2
    """... and this fraction of the angle turned since (frame to frame: turns within a move are not seen)."""

    def __post_init__(self) -> None:
        if not len(self.voxel_sizes_m) == len(self.max_correspondence_m) == len(self.iterations) > 0:
            raise ValueError("localisation: voxel_sizes_m, max_correspondence_m and iterations need one entry per scale")


@dataclass
class Registration:
    """What registering one frame gave."""

    T_map_cam: np.ndarray
    """(4, 4) the pose the frame is integrated at."""
    T_odom_cam: np.ndarray
    """(4, 4) its odometry pose."""
    accepted: bool
    fitness: float = 0.0
    rmse_m: float = 0.0
    reason: str = ""
    """Why it was rejected; "first view" when there was no map yet."""


def rotation_deg(T: np.ndarray) -> float:
    """Angle of a transform's rotation, degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1.0, 1.0))))


def jacobian(points: np.ndarray, normals: np.ndarray, planar: bool) -> np.ndarray:
    """Point-to-plane Jacobian rows of correspondences: (N, 3) for a planar motion (yaw, x, y),
    (N, 6) for a rigid one (rotation vector, translation), rotating about the points' centroid.

    A correspondence constrains the motion along its target normal ``n``: a translation ``t``
    moves its residual by ``n . t``, a rotation ``w`` about the centroid by ``n . (w x p)`` for the
    source point ``p`` relative to the centroid (metres: a 1 m lever weighs as a metre)."""
    centred = points - points.mean(axis=0)
    if planar:
        swing = normals[:, 1] * centred[:, 0] - normals[:, 0] * centred[:, 1]  # n . (z x p)
        return np.column_stack([swing, normals[:, 0], normals[:, 1]])
    return np.hstack([np.cross(centred, normals), normals])


def information_floor(points: np.ndarray, normals: np.ndarray, planar: bool = False) -> float:
    """Smallest eigenvalue of the mean information matrix ``J^T J / N`` of correspondences
    (:func:`jacobian`): near zero along a motion they do not constrain. Planes in three
    independent directions make every eigenvalue large; one plane leaves three at zero."""
    if len(points) < 6:
        return 0.0
    rows = jacobian(points, normals, planar)
    return float(np.linalg.eigvalsh(rows.T @ rows / len(rows))[0])


def point_to_plane_step(source: np.ndarray, pose: np.ndarray, target: np.ndarray, normals: np.ndarray,
                        tree: cKDTree, reach_m: float, planar: bool, min_information: float) -> np.ndarray | None:
    """One Gauss-Newton step (4, 4) of point-to-plane ICP: the small motion that best moves the
    ``source`` points (N, 3) at ``pose`` onto the tangent planes of their nearest ``target`` points
    within ``reach_m``; None when fewer than 6 correspond or nothing is constrained.

    Degeneracy-aware (Zhang, Kaess & Singh, "On degeneracy of optimization-based state estimation
    problems", ICRA 2016): the step is solved only along the information matrix's eigenvectors
    whose eigenvalue reaches ``min_information``; along the others (a wall seen alone lets the
    camera slide along it) the pose keeps what odometry said."""
    moved = source @ pose[:3, :3].T + pose[:3, 3]
    distance, index = tree.query(moved, distance_upper_bound=reach_m)
    matched = np.isfinite(distance)
    if matched.sum() < 6:
        return None
    p, q, n = moved[matched], target[index[matched]], normals[index[matched]]
    rows = jacobian(p, n, planar)
    residual = np.einsum("ij,ij->i", p - q, n)
    values, vectors = np.linalg.eigh(rows.T @ rows / len(rows))
    keep = values >= min_information
    if not keep.any():
        return None
    x = vectors[:, keep] @ ((vectors[:, keep].T @ (-rows.T @ residual / len(rows))) / values[keep])
    centre = p.mean(axis=0)
    if planar:
        rotation, translation = yaw_matrix(float(x[0])), np.array([x[1], x[2], 0.0])
    else:
        rotation, translation = Rotation.from_rotvec(x[:3]).as_matrix(), x[3:]
    return make_pose(rotation, centre - rotation @ centre + translation)


def camera_normals(points: np.ndarray, radius_m: float, neighbours: int = 12) -> np.ndarray:
    """Unit normals (N, 3) of camera-frame points (N, 3): the least-variance direction of each
    point's ``neighbours`` nearest within ``radius_m`` (PCA), turned toward the camera (the origin).
    Points with fewer than three neighbours get a zero normal (thinning drops them). Plain numpy
    and a k-d tree, so the result is the same in every process (a threaded estimate is not)."""
    distance, index = cKDTree(points).query(points, k=neighbours, distance_upper_bound=radius_m)
    valid = np.isfinite(distance)
    index = np.where(valid, index, np.arange(len(points))[:, None])
    near = points[index].astype(np.float64)
    weight = valid[..., None].astype(np.float64)
    count = np.maximum(weight.sum(axis=1), 1.0)
    centred = (near - (near * weight).sum(axis=1, keepdims=True) / count[:, None]) * weight
    covariance = np.einsum("nki,nkj->nij", centred, centred) / count[:, :, None]
    normals = np.linalg.eigh(covariance)[1][:, :, 0]
    normals[np.einsum("ij,ij->i", normals, points) > 0] *= -1
    normals[valid.sum(axis=1) < 3] = 0.0
    return normals.astype(np.float32)


def thin(points: np.ndarray, normals: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """One point per ``voxel_m`` voxel: the mean of its points (N, 3) and their unit mean normal,
    in voxel order (deterministic, unlike a hash map's); voxels whose normals cancel are dropped."""
    keys = np.floor(points / voxel_m).astype(np.int64)
    inverse = np.unique(keys, axis=0, return_inverse=True)[1].ravel()
    count = np.bincount(inverse).astype(np.float64)[:, None]
    mean = np.stack([np.bincount(inverse, weights=points[:, k]) for k in range(3)], axis=1) / count
    direction = np.stack([np.bincount(inverse, weights=normals[:, k]) for k in range(3)], axis=1)
    length = np.linalg.norm(direction, axis=1)
    keep = length > 1e-6 * count[:, 0]
    return mean[keep].astype(np.float32), (direction[keep] / length[keep, None]).astype(np.float32)


class Localiser:
    """The point map and the correction of one scan."""

    def __init__(self, config: LocalisationConfig, intake: IntakeConfig):
        self.config, self.intake = config, intake
        self.T_map_odom = np.eye(4)
        self.map_points = np.zeros((0, 3), np.float32)
        self.map_normals = np.zeros((0, 3), np.float32)
        self.last: Registration | None = None
        """The latest frame's registration."""
        self.previous: np.ndarray | None = None
        """Odometry pose of the frame before."""
        self.driven_m = 0.0
        """Odometry's path length since the last accepted registration, metres (frame to frame)."""
        self.turned_deg = 0.0
        """Odometry's turning since then, degrees."""
        self.accepted_frames = 0
        """Frames whose registration was accepted (not checkpointed: a count of this process's work)."""

    def register(self, frame: RGBDFrame) -> Registration:
        """The pose to integrate ``frame`` at; changes nothing until :meth:`commit`."""
        T_odom_cam = np.asarray(frame.T_world_cam if frame.T_odom_cam is None else frame.T_odom_cam, dtype=np.float64)
        guess = self.T_map_odom @ T_odom_cam
        if not self.config.enabled or not len(self.map_points):
            return Registration(guess, T_odom_cam, accepted=False, reason="disabled" if not self.config.enabled
                                else "first view")
        points = camera_points(frame, self.config.frame_columns, self.intake)
        if len(points) < 100:
            return Registration(guess, T_odom_cam, accepted=False, reason=f"{len(points)} valid depth points")
        found, fitness, rmse, floor = self._icp(points, guess)  # floor: the best-constrained direction's information
        correction = found @ np.linalg.inv(T_odom_cam)
        if self.config.planar:
            correction = planar(correction)
        # how far the registration moves the camera from where odometry (and the last correction) put it
        jump = np.linalg.inv(guess) @ correction @ T_odom_cam
        jump_m = float(np.linalg.norm(jump[:3, 3]))
        jump_deg = rotation_deg(jump)
        allowed_m, allowed_deg = self.allowed_jump(T_odom_cam)
        reason = ""
        if floor < self.config.min_information:
            reason = f"degenerate geometry (information {floor:.3f} < {self.config.min_information} in every direction)"
        elif fitness < self.config.min_fitness:
            reason = f"fitness {fitness:.2f} < {self.config.min_fitness}"
        elif rmse > self.config.max_rmse_m:
            reason = f"rmse {rmse * 100:.1f} cm > {self.config.max_rmse_m * 100:.1f} cm"
        if not reason and (jump_m > allowed_m or jump_deg > allowed_deg):
            reason = (f"jump of {jump_m:.2f} m, {jump_deg:.1f}° beyond odometry's possible drift "
                      f"({allowed_m:.2f} m, {allowed_deg:.1f}°)")
        if reason:
            return Registration(guess, T_odom_cam, accepted=False, fitness=fitness, rmse_m=rmse, reason=reason)
        return Registration(correction @ T_odom_cam, T_odom_cam, accepted=True, fitness=fitness, rmse_m=rmse)

    def allowed_jump(self, T_odom_cam: np.ndarray) -> tuple[float, float]:
        """How far (m, degrees) odometry may have drifted from the last accepted registration to
        the frame at ``T_odom_cam``."""
        driven_m, turned_deg = self.driven_m, self.turned_deg
        if self.previous is not None:
            step = np.linalg.inv(self.previous) @ T_odom_cam
            driven_m += float(np.linalg.norm(step[:3, 3]))
            turned_deg += rotation_deg(step)
        return (self.config.max_jump_m + self.config.jump_per_m * driven_m,
                self.config.max_jump_deg + self.config.jump_deg_per_m * driven_m + self.config.jump_per_turn * turned_deg)

    def _icp(self, points: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, float, float, float]:
        """Point-to-plane ICP of camera-frame ``points`` onto the map from ``guess``, coarse to fine:
        (T_map_cam, fitness, rmse, largest information eigenvalue) at the finest scale."""
        pose = guess.copy()
        for voxel, reach, iterations in zip(self.config.voxel_sizes_m, self.config.max_correspondence_m,
                                            self.config.iterations, strict=True):
            source = thin(points, np.ones_like(points), voxel)[0]
            target, normals = thin(self.map_points, self.map_normals, voxel)
            tree = cKDTree(target)
            for _ in range(iterations):
                step = point_to_plane_step(source, pose, target, normals, tree, reach, self.config.planar,
                                           self.config.min_information)
                if step is None:
                    break
                pose = step @ pose
                if np.linalg.norm(step[:3, 3]) < 1e-5 and abs(np.trace(step[:3, :3]) - 3) < 1e-9:
                    break
        tree = cKDTree(self.map_points)
        moved = points @ pose[:3, :3].T + pose[:3, 3]
        distance, index = tree.query(moved, distance_upper_bound=self.config.max_correspondence_m[-1])
        matched = np.isfinite(distance)
        if not matched.any():
            return pose, 0.0, 0.0, 0.0  # no correspondence: fitness 0 rejects it
        normals = self.map_normals[index[matched]]
        residual = np.einsum("ij,ij->i", moved[matched] - self.map_points[index[matched]], normals)
        rows = jacobian(moved[matched], normals, self.config.planar)
        best = float(np.linalg.eigvalsh(rows.T @ rows / len(rows))[-1]) if matched.sum() >= 6 else 0.0
        return pose, float(matched.mean()), float(np.sqrt(np.mean(residual ** 2))), best

    def commit(self, frame: RGBDFrame, registration: Registration) -> None:
        """Take ``registration``'s correction (if accepted) and add the frame to the map at its pose."""
        if registration.accepted:
            self.T_map_odom = registration.T_map_cam @ np.linalg.inv(registration.T_odom_cam)
        if registration.accepted:
            self.driven_m = self.turned_deg = 0.0
            self.accepted_frames += 1
        elif self.previous is not None:
            step = np.linalg.inv(self.previous) @ registration.T_odom_cam
            self.driven_m += float(np.linalg.norm(step[:3, 3]))
            self.turned_deg += rotation_deg(step)
        self.previous = registration.T_odom_cam.copy()
        self.last = registration
        if self.config.enabled and (registration.accepted or self.config.map_rejected or not len(self.map_points)):
            self._add(camera_points(frame, self.config.frame_columns, self.intake), registration.T_map_cam)

    def _add(self, points_cam: np.ndarray, T_map_cam: np.ndarray) -> None:
        if len(points_cam) < 10:
            return
        normals = camera_normals(points_cam, self.config.normal_radius_m)
        rotation, translation = T_map_cam[:3, :3].astype(np.float32), T_map_cam[:3, 3].astype(np.float32)
        points = np.vstack([self.map_points, points_cam @ rotation.T + translation])
        normals = np.vstack([self.map_normals, normals @ rotation.T])
        self.map_points, self.map_normals = thin(points, normals, self.config.map_voxel_m)
        self.map_points = self.map_points[-self.config.max_map_points:]
        self.map_normals = self.map_normals[-self.config.max_map_points:]

    @property
    def nbytes(self) -> int:
        return self.map_points.nbytes + self.map_normals.nbytes

    def to_state(self) -> dict[str, Any]:
        return {"T_map_odom": self.T_map_odom.tolist(), "points": self.map_points, "normals": self.map_normals,
                "previous": None if self.previous is None else self.previous.tolist(),
                "driven_m": self.driven_m, "turned_deg": self.turned_deg}

    def load_state(self, state: dict[str, Any]) -> None:
        T_map_odom = np.array(state["T_map_odom"], dtype=np.float64).reshape(4, 4)
        if not is_rigid(T_map_odom):
            raise ValueError("checkpoint: T_map_odom is not a rigid transform")
        points = np.asarray(state["points"], dtype=np.float32).reshape(-1, 3)
        normals = np.asarray(state["normals"], dtype=np.float32).reshape(-1, 3)
        if len(points) != len(normals):
            raise ValueError("checkpoint: the localisation map's points and normals differ in number")
        self.T_map_odom, self.map_points, self.map_normals = T_map_odom, points, normals
        self.previous = None if state["previous"] is None else np.array(state["previous"], dtype=np.float64).reshape(4, 4)
        self.driven_m, self.turned_deg = float(state["driven_m"]), float(state["turned_deg"])

