"""Localisation: each frame registered against the fused map before it is integrated (docs/localisation.md).

Odometry drifts; the map must not. Fusion keeps a point map of what it integrated (voxel-thinned,
with normals) and registers every frame against it by point-to-plane ICP, coarse to fine,
starting from the odometry pose moved by the current correction. The registration is weighed
against odometry's prediction by their uncertainties (:mod:`services.fusion.pose_prior`, a planar
Kalman filter), so a registration moves the pose only as far as it knows more than odometry. The
result is the map-to-odometry correction ``T_map_odom`` (planar for a ground robot: x, y, yaw),
which fusion applies to what it integrates and publishes for capture to apply to the planner's
goals. The ICP is our own (numpy and scipy's k-d tree: deterministic, so a restored checkpoint
continues exactly as the scan would have). A registration is rejected, and the prediction kept,
when it is poor (low fitness, high residual), degenerate (the correspondences do not pin down
every degree of freedom: a bare wall lets the camera slide along it; judged by the eigenvalues of
the point-to-plane information matrix), or further from the prediction than both can err (a
chi-square gate). A frame that contradicts the map at a pose odometry no longer vouches for is
kept out of the map. Frame-to-model only: consecutive frames overlap, so frame-to-frame RGB-D
odometry adds nothing the model does not give.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from common.geometry import is_rigid, make_pose, rotation_angle_deg, yaw_matrix
from common.map_frame import planar
from common.messages import RGBDFrame
from services.fusion import pose_prior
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
    min_fitness: float = 0.4
    """Reject when fewer of the frame's points than this have a map correspondence."""
    max_rmse_m: float = 0.03
    """Reject when their RMS residual is larger, metres."""
    min_information: float = 0.005
    """Reject when the smallest eigenvalue of the per-point information matrix (rotation rows in
    metres at a 1 m lever) is below this: a direction the correspondences do not constrain."""
    odometry_per_m: float = 0.04
    """Odometry's position error per metre driven, 1σ fraction (the simulated base: 2 % wheel
    radius, 1 % distance noise; docs/localisation.md), with margin for a real base."""
    odometry_deg_per_m: float = 1.5
    """Odometry's heading error per metre driven, degrees, 1σ (simulated: 1°/m)."""
    odometry_per_turn: float = 0.1
    """Odometry's heading error per angle turned between frames, 1σ fraction (simulated: 2 %
    wheelbase, 1 % noise; with margin: turns within a move that cancel out are not seen)."""
    odometry_floor_m: float = 0.002
    """Odometry's position error added per frame however little it moved, metres, 1σ."""
    odometry_floor_deg: float = 2.0
    """Odometry's heading error added per frame, degrees, 1σ (wide: a turn out and back between two
    frames is not seen, and a registration's heading, on a lever of metres, is the better one)."""
    registration_sigma_m: float = 0.01
    """Effective accuracy of one registration per unit of per-point information, metres: what the
    map's own errors and correspondence bias leave, not the per-point noise that averages out
    (the registration's covariance is this squared over the information matrix)."""
    gate_chi2: float = 16.3
    """Reject a registration whose squared Mahalanobis distance from odometry's prediction
    exceeds this (chi-square, 3 degrees of freedom: 99.9 %)."""
    map_sigma_m: float = 0.03
    """A frame whose registration was rejected is added to the map only when its pose's position
    error is below this, metres, 1σ (an error taken into the map stays)."""
    map_sigma_deg: float = 1.0
    """... and its heading error below this, degrees, 1σ."""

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
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    """(3, 3) error covariance of ``T_map_cam``'s planar pose (yaw rad, x m, y m; :mod:`services.fusion.pose_prior`)."""


def jacobian(points: np.ndarray, normals: np.ndarray, planar: bool, centre: np.ndarray | None = None) -> np.ndarray:
    """Point-to-plane Jacobian rows of correspondences: (N, 3) for a planar motion (yaw, x, y),
    (N, 6) for a rigid one (rotation vector, translation), rotating about ``centre`` (3,) (default
    the points' centroid; the odometry prior's errors turn about the camera).

    A correspondence constrains the motion along its target normal ``n``: a translation ``t``
    moves its residual by ``n . t``, a rotation ``w`` about the centre by ``n . (w x p)`` for the
    source point ``p`` relative to the centre (metres: a 1 m lever weighs as a metre)."""
    centred = points - (points.mean(axis=0) if centre is None else centre)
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


class PointMap:
    """Voxel-thinned map points with normals, in the map frame."""

    def __init__(self, voxel_m: float, max_points: int):
        self.voxel_m, self.max_points = voxel_m, max_points
        self.points = np.zeros((0, 3), np.float32)
        self.normals = np.zeros((0, 3), np.float32)
        self._tree: cKDTree | None = None

    def __len__(self) -> int:
        return len(self.points)

    @property
    def tree(self) -> cKDTree:
        """A KD-tree of the points, built once per change of the map."""
        if self._tree is None:
            self._tree = cKDTree(self.points)
        return self._tree

    def add(self, points: np.ndarray, normals: np.ndarray) -> None:
        """Add map-frame points (N, 3) with unit normals (N, 3), thinned with what is there."""
        thinned = thin(np.vstack([self.points, points]), np.vstack([self.normals, normals]), self.voxel_m)
        self.points, self.normals = (a[-self.max_points:] for a in thinned)
        self._tree = None

    def to_state(self) -> dict[str, np.ndarray]:
        return {"points": self.points, "normals": self.normals}

    def load_state(self, state: dict[str, Any]) -> None:
        points = np.asarray(state["points"], dtype=np.float32).reshape(-1, 3)
        normals = np.asarray(state["normals"], dtype=np.float32).reshape(-1, 3)
        if len(points) != len(normals):
            raise ValueError("checkpoint: the localisation map's points and normals differ in number")
        self.points, self.normals = points, normals
        self._tree = None


class Localiser:
    """The point map, the correction and its uncertainty of one scan.

    The map holds the frames whose registration was accepted and those odometry alone still
    places well (:meth:`well_localised`); a frame odometry has carried far from the last
    registration stays out, so its error does not enter the map and chain into later frames.
    """

    def __init__(self, config: LocalisationConfig, intake: IntakeConfig):
        self.config, self.intake = config, intake
        self.T_map_odom = np.eye(4)
        self.map = PointMap(config.map_voxel_m, config.max_map_points)
        self.last: Registration | None = None
        """The latest frame's registration."""
        self.previous: np.ndarray | None = None
        """Odometry pose of the frame before."""
        self.covariance = np.zeros((3, 3))
        """Error covariance of the frame before's map pose (planar: yaw rad, x m, y m); zero at the
        start, whose pose defines the map."""
        self.accepted_frames = 0
        """Frames whose registration was accepted (not checkpointed: a count of this process's work)."""

    def predict(self, T_odom_cam: np.ndarray) -> np.ndarray:
        """Error covariance (3, 3) of odometry's prediction ``T_map_odom @ T_odom_cam``: the previous
        frame's, grown by the odometry step to this one (:func:`pose_prior.propagate`)."""
        if self.previous is None:
            return self.covariance.copy()
        step = np.linalg.inv(self.previous) @ T_odom_cam
        driven_m, turned = float(np.linalg.norm(step[:2, 3])), np.radians(rotation_angle_deg(step))
        process = np.array([np.radians(self.config.odometry_floor_deg + self.config.odometry_deg_per_m * driven_m)
                            + self.config.odometry_per_turn * turned,
                            *(2 * [self.config.odometry_floor_m + self.config.odometry_per_m * driven_m])])
        displacement = self.T_map_odom[:2, :2] @ (T_odom_cam[:2, 3] - self.previous[:2, 3])
        return pose_prior.propagate(self.covariance, displacement, process)

    def register(self, frame: RGBDFrame) -> Registration:
        """The pose to integrate ``frame`` at; changes nothing until :meth:`commit`.

        Odometry under the current correction predicts it; an ICP registration against the map
        that passes the quality gates and lies within what both can err (chi-square) corrects it
        in proportion to their information (:func:`pose_prior.fuse`)."""
        T_odom_cam = np.asarray(frame.T_world_cam if frame.T_odom_cam is None else frame.T_odom_cam, dtype=np.float64)
        guess = self.T_map_odom @ T_odom_cam
        predicted = self.predict(T_odom_cam)
        if not self.config.enabled or not len(self.map):
            return Registration(guess, T_odom_cam, accepted=False, covariance=predicted,
                                reason="disabled" if not self.config.enabled else "first view")
        points = camera_points(frame, self.config.frame_columns, self.intake)
        if len(points) < 100:
            return Registration(guess, T_odom_cam, accepted=False, covariance=predicted,
                                reason=f"{len(points)} valid depth points")
        found, fitness, rmse, best, information = self._icp(points, guess)
        if self._alignment_cost(points, found) >= self._alignment_cost(points, guess):
            found = guess  # ICP slid off a pose that explains the frame as well: the frame confirms the prediction
        correction = found @ np.linalg.inv(T_odom_cam)
        if self.config.planar:
            correction = planar(correction)
        registered = correction @ T_odom_cam
        delta = pose_prior.planar_delta(guess, registered)
        information = information / self.config.registration_sigma_m ** 2
        floor = self.config.min_information / self.config.registration_sigma_m ** 2
        reason = ""
        if best < self.config.min_information:
            reason = f"degenerate geometry (information {best:.3f} < {self.config.min_information} in every direction)"
        elif fitness < self.config.min_fitness:
            reason = f"fitness {fitness:.2f} < {self.config.min_fitness}"
        elif rmse > self.config.max_rmse_m:
            reason = f"rmse {rmse * 100:.1f} cm > {self.config.max_rmse_m * 100:.1f} cm"
        elif (distance_sq := pose_prior.mahalanobis_sq(predicted, information, delta, floor)) > self.config.gate_chi2:
            reason = (f"jump of {np.linalg.norm(delta[1:]):.2f} m, {np.degrees(abs(delta[0])):.1f}° is "
                      f"{np.sqrt(distance_sq):.1f}σ from odometry's prediction (gate {np.sqrt(self.config.gate_chi2):.1f}σ)")
        if reason:
            return Registration(guess, T_odom_cam, accepted=False, fitness=fitness, rmse_m=rmse, reason=reason,
                                covariance=predicted)
        fused, covariance = pose_prior.fuse(predicted, information, delta)
        # the registration moved back by what the prior keeps of its correction (off-plane parts untouched)
        T_map_cam = pose_prior.apply_delta(registered, fused - delta)
        return Registration(T_map_cam, T_odom_cam, accepted=True, fitness=fitness, rmse_m=rmse, covariance=covariance)

    def _alignment_cost(self, points: np.ndarray, T_map_cam: np.ndarray) -> float:
        """Mean squared distance, m², of camera-frame ``points`` at ``T_map_cam`` to the map, each
        truncated at the finest correspondence distance: how well a pose explains the frame, unmatched
        points counting fully (ICP's own residual covers the matched ones only, so it cannot tell a
        slide along a repetitive wall from a correction)."""
        reach = self.config.max_correspondence_m[-1]
        distance, _ = self.map.tree.query(points @ T_map_cam[:3, :3].T + T_map_cam[:3, 3], distance_upper_bound=reach)
        return float(np.mean(np.square(np.minimum(distance, reach))))

    def _icp(self, points: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, float, float, float, np.ndarray]:
        """Point-to-plane ICP of camera-frame ``points`` onto the map from ``guess``, coarse to fine:
        (T_map_cam, fitness, rmse, largest information eigenvalue about the correspondences' centroid,
        planar information matrix (3, 3) about the camera) at the finest scale."""
        pose = guess.copy()
        for voxel, reach, iterations in zip(self.config.voxel_sizes_m, self.config.max_correspondence_m,
                                            self.config.iterations, strict=True):
            source = thin(points, np.ones_like(points), voxel)[0]
            target_points, target_normals = thin(self.map.points, self.map.normals, voxel)
            tree = cKDTree(target_points)
            for _ in range(iterations):
                step = point_to_plane_step(source, pose, target_points, target_normals, tree, reach,
                                           self.config.planar, self.config.min_information)
                if step is None:
                    break
                pose = step @ pose
                if np.linalg.norm(step[:3, 3]) < 1e-5 and abs(np.trace(step[:3, :3]) - 3) < 1e-9:
                    break
        moved = points @ pose[:3, :3].T + pose[:3, 3]
        distance, index = self.map.tree.query(moved, distance_upper_bound=self.config.max_correspondence_m[-1])
        matched = np.isfinite(distance)
        if matched.sum() < 6:
            return pose, float(matched.mean()), 0.0, 0.0, np.zeros((3, 3))  # too few correspondences: rejected
        normals = self.map.normals[index[matched]]
        residual = np.einsum("ij,ij->i", moved[matched] - self.map.points[index[matched]], normals)
        rows = jacobian(moved[matched], normals, self.config.planar)
        best = float(np.linalg.eigvalsh(rows.T @ rows / len(rows))[-1])
        about_camera = jacobian(moved[matched], normals, planar=True, centre=pose[:3, 3])
        return (pose, float(matched.mean()), float(np.sqrt(np.mean(residual ** 2))), best,
                about_camera.T @ about_camera / len(about_camera))

    def well_localised(self, covariance: np.ndarray) -> bool:
        """Whether a pose with error ``covariance`` (3, 3) is good enough for the map without a registration."""
        position_m = float(np.sqrt(np.linalg.eigvalsh(covariance[1:, 1:])[-1]))
        return position_m <= self.config.map_sigma_m and np.degrees(np.sqrt(covariance[0, 0])) <= self.config.map_sigma_deg

    def unmapped(self, registration: Registration) -> bool:
        """Whether a rejected frame saw too little of the map to be registered (new territory: the
        map can only grow there at the pose odometry gives)."""
        return not registration.accepted and registration.fitness < self.config.min_fitness

    def commit(self, frame: RGBDFrame, registration: Registration) -> None:
        """Take ``registration``'s correction (if accepted) and uncertainty, and add the frame to the
        map at its pose if it was accepted, is still well localised, or the map is empty (the first
        frame defines it)."""
        if registration.accepted:
            correction = registration.T_map_cam @ np.linalg.inv(registration.T_odom_cam)
            self.T_map_odom = planar(correction) if self.config.planar else correction
            self.accepted_frames += 1
        self.covariance = registration.covariance.copy()
        self.previous = registration.T_odom_cam.copy()
        self.last = registration
        if not self.config.enabled or not (registration.accepted or not len(self.map) or self.unmapped(registration)
                                           or self.well_localised(registration.covariance)):
            return
        points_cam = camera_points(frame, self.config.frame_columns, self.intake)
        if len(points_cam) < 10:
            return
        rotation, translation = registration.T_map_cam[:3, :3].astype(np.float32), registration.T_map_cam[:3, 3].astype(np.float32)
        self.map.add(points_cam @ rotation.T + translation,
                     camera_normals(points_cam, self.config.normal_radius_m) @ rotation.T)

    @property
    def nbytes(self) -> int:
        return self.map.points.nbytes + self.map.normals.nbytes

    def to_state(self) -> dict[str, Any]:
        return {"T_map_odom": self.T_map_odom.tolist(), **self.map.to_state(),
                "previous": None if self.previous is None else self.previous.tolist(),
                "covariance": self.covariance.tolist()}

    def load_state(self, state: dict[str, Any]) -> None:
        T_map_odom = np.array(state["T_map_odom"], dtype=np.float64).reshape(4, 4)
        if not is_rigid(T_map_odom):
            raise ValueError("checkpoint: T_map_odom is not a rigid transform")
        covariance = np.array(state["covariance"], dtype=np.float64).reshape(3, 3)
        if not np.all(np.isfinite(covariance)) or np.linalg.eigvalsh((covariance + covariance.T) / 2)[0] < -1e-12:
            raise ValueError("checkpoint: the localisation covariance is not a covariance")
        self.map.load_state(state)
        self.T_map_odom, self.covariance = T_map_odom, covariance
        self.previous = None if state["previous"] is None else np.array(state["previous"], dtype=np.float64).reshape(4, 4)
