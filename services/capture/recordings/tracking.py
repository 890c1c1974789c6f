"""Camera poses of a recording that carries none, from its RGB-D frames alone (docs/recordings.md).

A hand-held RealSense recording has no odometry; :class:`RGBDTracker` gives each frame a pose:

1. **The world frame from the floor.** The first frame that shows a floor (the lowest large plane
   whose normal points roughly up the image, found by RANSAC) fixes the world: z up from the floor
   plane, the floor at z = 0, the origin under the camera, +x the camera's heading on the floor.
2. **Frame-to-keyframe registration.** Each frame's depth is registered against the last
   keyframe by projective point-to-plane ICP (KinectFusion's association, Newcombe et al. 2011;
   Huber-weighted Gauss-Newton), as a MAP estimate under a constant-velocity prior: the frame is
   expected where the last motion would take it, and the registration moves it from there as far
   as the geometry says. Where the geometry constrains nothing (a bare wall lets the camera slide
   along it) the guess stands; a registration that matches too little of the frame, or lands
   further from the guess than the prior allows (chi-square), is not trusted and the frame keeps
   the guess (coasts), for a few frames at most. A frame that moved far enough from its keyframe,
   or overlaps it little, becomes the next keyframe.
3. **Motion models.** ``rigid`` solves every rigid motion (a hand-held camera); ``level`` only a
   turn about the vertical, a tilt and a shift on the floor, at the start's height and never
   rolling (a camera on a base without odometry): fewer directions to slide along at a bare wall.
4. **The floor against drift** (``rigid``). On every keyframe that shows the floor near where it
   should be, the pose is turned and lifted so that the floor lies at z = 0 again: height, pitch
   and roll do not drift. Position and heading on the floor drift as odometry does, and fusion's
   localisation corrects them against the map as it does a base's odometry (docs/localisation.md).

Its limits are those of geometry-only tracking: a camera that turns fast while it sees only a bare
wall or floor has nothing to register against, and the guess it keeps then errs by what the motion
changed (docs/recordings.md gives the figures).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from common.geometry import camera_heading, camera_pose, rotation_angle_deg
from services.capture.recordings import RecordedFrame

log = logging.getLogger(__name__)

GATE = {"rigid": 22.46, "level": 18.47}
"""Per motion model, chi-square at 99.9 % for its degrees of freedom (6, 4): a registration further
from the guess (squared Mahalanobis distance under the prior) is not trusted."""
MOTIONS = tuple(GATE)


@dataclass
class TrackingConfig:
    """RGB-D tracking of a recording without poses (``capture.file.tracking``)."""

    depth_max_m: float = 4.0
    """Depth beyond this is ignored, metres."""
    samples: int = 4000
    """Depth pixels of a frame registered against the keyframe."""
    reach_m: tuple[float, ...] = (0.2, 0.1, 0.05, 0.03)
    """Largest distance of a matched pair in each round of the registration, coarse to fine, metres."""
    iterations: tuple[int, ...] = (10, 10, 10, 10)
    """Gauss-Newton iterations per round at most."""
    huber_m: float = 0.02
    """Residuals beyond this weigh less (Huber), metres."""
    min_fitness: float = 0.3
    """A registration matching less than this share of the frame's points is not trusted: the frame
    keeps the guess (coasts)."""
    keyframe_translation_m: float = 0.1
    """A frame this far from its keyframe becomes the next keyframe..."""
    keyframe_rotation_deg: float = 5.0
    """... or turned this much from it..."""
    keyframe_fitness: float = 0.5
    """... or overlapping it less than this."""
    prior_rotation_deg: float = 15.0
    """How far a frame's turn may stray from the last frame's, 1σ, degrees: where the geometry does
    not constrain the registration (a bare wall) the frame keeps the constant-velocity guess."""
    prior_translation_m: float = 0.1
    """The same for its travel, 1σ, metres."""
    motion: str = "rigid"
    """How the camera may move: "rigid", every way (a hand-held camera), or "level", at a fixed
    height without rolling (a camera on a base without odometry, its tilt free): each frame then
    solves only a turn about the vertical, a tilt and a shift on the floor."""
    max_coasting: int = 10
    """After this many frames in a row on the guess alone the camera counts as lost: frames get no
    pose until one registers against the keyframe again."""
    registration_sigma_m: float = 0.01
    """Effective accuracy of a pixel's point-to-plane residual, metres (weighs the registration)."""
    floor_samples: int = 4000
    """Depth pixels sampled for a floor fit."""
    floor_distance_m: float = 0.02
    """RANSAC inlier distance of the floor plane, metres."""
    min_floor_share: float = 0.05
    """A plane is a floor when it holds at least this share of the sampled pixels."""
    max_floor_tilt_deg: float = 50.0
    """The first frame's floor normal lies within this angle of the image's up direction."""
    floor_correction_band_m: float = 0.1
    """On a keyframe, points within this of z = 0 are floor candidates; a floor fit further off is
    not trusted, metres."""
    floor_correction_tilt_deg: float = 5.0
    """A keyframe's floor fit tilted more than this from z is not trusted, degrees."""

    def __post_init__(self) -> None:
        if self.motion not in MOTIONS:
            raise ValueError(f"tracking.motion: expected one of {MOTIONS}, got {self.motion!r}")
        if not self.reach_m or len(self.reach_m) != len(self.iterations):
            raise ValueError(f"tracking: reach_m and iterations need one entry per round, got {len(self.reach_m)} "
                             f"and {len(self.iterations)}")


def sample_points(frame: RecordedFrame, count: int, depth_max_m: float, rng: np.random.Generator) -> np.ndarray:
    """Up to ``count`` camera-frame points (N, 3) of valid depth pixels (:func:`vertex_map`), drawn at random."""
    vertices = vertex_map(frame, depth_max_m)
    points = vertices[vertices[..., 2] > 0]
    return points[rng.choice(len(points), count, replace=False)] if len(points) > count else points


def fit_plane(points: np.ndarray, distance_m: float, rng: np.random.Generator,
              trials: int = 200) -> tuple[np.ndarray, float, np.ndarray] | None:
    """RANSAC plane n·p + d = 0 of ``points`` (N, 3): unit normal, offset, inlier mask (None: too few points).

    The plane is refined by least squares over its inliers."""
    if len(points) < 3:
        return None
    best = np.zeros(len(points), dtype=bool)
    for _ in range(trials):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        normal = np.cross(b - a, c - a)
        norm = np.linalg.norm(normal)
        if norm < 1e-9:
            continue
        normal /= norm
        inliers = np.abs((points - a) @ normal) <= distance_m
        if inliers.sum() > best.sum():
            best = inliers
    if best.sum() < 3:
        return None
    centre = points[best].mean(axis=0)
    normal = np.linalg.svd(points[best] - centre, full_matrices=False)[2][2]
    inliers = np.abs((points - centre) @ normal) <= distance_m
    return normal, float(-normal @ centre), inliers


def floor_in_camera(points: np.ndarray, config: TrackingConfig, rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
    """The floor seen in camera-frame ``points`` (N, 3): its normal toward the camera and the
    camera's height above it; None when no plane qualifies.

    Planes are peeled off by RANSAC, largest first; one qualifies when it holds enough points and its
    normal is within ``max_floor_tilt_deg`` of the image's up (-y); the lowest qualifying one is the floor.
    """
    up = np.array([0.0, -1.0, 0.0])
    floors, remaining = [], points
    for _ in range(4):
        if len(remaining) < config.min_floor_share * len(points):
            break
        plane = fit_plane(remaining, config.floor_distance_m, rng)
        if plane is None:
            break
        normal, offset, inliers = plane
        if inliers.sum() < config.min_floor_share * len(points):
            break
        if offset < 0:  # orient the normal toward the camera (the origin): n·0 + d > 0
            normal, offset = -normal, -offset
        if normal @ up >= math.cos(math.radians(config.max_floor_tilt_deg)):
            floors.append((normal, offset))
        remaining = remaining[~inliers]
    if not floors:
        return None
    return max(floors, key=lambda plane: plane[1])


def world_from_floor(normal: np.ndarray, height_m: float) -> np.ndarray:
    """``T_world_cam`` (4, 4) of a camera ``height_m`` above a floor of camera-frame ``normal`` (up):
    z up, origin on the floor under the camera, +x the optical axis's heading on the floor."""
    z = normal / np.linalg.norm(normal)
    forward = np.array([0.0, 0.0, 1.0]) - z[2] * z
    if np.linalg.norm(forward) < 1e-6:  # looking straight down: the image's up is the heading
        forward = np.array([0.0, -1.0, 0.0]) - z[1] * z
    x = forward / np.linalg.norm(forward)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.vstack([x, y, z])  # rows: world axes in camera coordinates -> R_world_cam
    T[:3, 3] = [0.0, 0.0, height_m]
    return T


def level_on_floor(T_world_cam: np.ndarray, normal_world: np.ndarray, offset_world: float) -> np.ndarray:
    """``T_world_cam`` turned about the camera (no yaw) and lifted so that the world plane
    n·p + d = 0 (normal up) becomes z = 0."""
    from scipy.spatial.transform import Rotation

    n = normal_world / np.linalg.norm(normal_world)
    axis = np.cross(n, [0.0, 0.0, 1.0])  # the shortest turn from n to z: about n x z
    sine = np.linalg.norm(axis)
    R = Rotation.from_rotvec(axis / sine * math.atan2(sine, n[2])).as_matrix() if sine > 1e-12 else np.eye(3)
    centre = T_world_cam[:3, 3]
    floor_point = -offset_world * n  # a point of the plane
    height_after = float((R @ (floor_point - centre) + centre)[2])
    corrected = np.eye(4)
    corrected[:3, :3] = R @ T_world_cam[:3, :3]
    corrected[:3, 3] = centre - [0.0, 0.0, height_after]
    return corrected


def level(T_world_cam: np.ndarray, height_m: float) -> np.ndarray:
    """``T_world_cam`` at ``height_m`` above the floor, unrolled: its position on the floor, heading and tilt kept."""
    yaw, pitch = camera_heading(T_world_cam)
    return camera_pose(np.array([T_world_cam[0, 3], T_world_cam[1, 3], height_m]), yaw, pitch)


def vertex_map(frame: RecordedFrame, depth_max_m: float) -> np.ndarray:
    """Camera-frame points (H, W, 3) of every pixel, z = 0 where the depth is invalid or beyond ``depth_max_m``."""
    depth = frame.depth.astype(np.float64) * frame.depth_scale
    depth[depth > depth_max_m] = 0.0
    v, u = np.indices(depth.shape)
    K = frame.K
    return np.stack([(u - K[0, 2]) * depth / K[0, 0], (v - K[1, 2]) * depth / K[1, 1], depth], axis=-1)


def normal_map(vertices: np.ndarray, step_px: int = 4, max_step_m: float = 0.1) -> np.ndarray:
    """Unit normals (H, W, 3) of a vertex map by central differences ``step_px`` pixels either side
    (a wider baseline than the next pixel, whose depth noise would swamp the slope), turned toward
    the camera; zero near the border, where a neighbour is missing, or across a depth jump of more
    than ``max_step_m``."""
    k = step_px
    normals = np.zeros_like(vertices)
    centre = vertices[k:-k, k:-k]
    dx = vertices[k:-k, 2 * k:] - vertices[k:-k, :-2 * k]
    dy = vertices[2 * k:, k:-k] - vertices[:-2 * k, k:-k]
    cross = np.cross(dx, dy)
    length = np.linalg.norm(cross, axis=-1)
    z = vertices[..., 2]
    valid = ((z[k:-k, 2 * k:] > 0) & (z[k:-k, :-2 * k] > 0) & (z[2 * k:, k:-k] > 0) & (z[:-2 * k, k:-k] > 0)
             & (centre[..., 2] > 0) & (np.abs(dx[..., 2]) < max_step_m) & (np.abs(dy[..., 2]) < max_step_m)
             & (length > 1e-12))
    inner = np.where(valid[..., None], cross / np.maximum(length, 1e-12)[..., None], 0.0)
    inner[np.einsum("hwi,hwi->hw", inner, centre) > 0] *= -1
    normals[k:-k, k:-k] = inner
    return normals


def twist_pose(twist: np.ndarray) -> np.ndarray:
    """The rigid transform (4, 4) of a twist (6,), rotation vector first, then translation."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.from_rotvec(twist[:3]).as_matrix(), twist[3:]
    return T


class RGBDTracker:
    """Poses of consecutive RGB-D frames of one recording (module docstring)."""

    def __init__(self, config: TrackingConfig | None = None, seed: int = 0):
        self.config = config or TrackingConfig()
        self.rng = np.random.default_rng(seed)
        self.key_vertices: np.ndarray | None = None
        """The last keyframe's vertex map (H, W, 3)."""
        self.key_normals: np.ndarray | None = None
        self.key_K: np.ndarray | None = None
        self.T_world_key: np.ndarray | None = None
        self.T_world_last: np.ndarray | None = None
        self.velocity = np.eye(4)
        """The last frame-to-frame motion, T_prev_cur (the constant-velocity guess)."""
        self.coasting = 0
        """Frames in a row placed by the guess alone."""
        self.counts = {"tracked": 0, "coasted": 0, "lost": 0, "keyframes": 0, "floor_corrections": 0,
                       "before_floor": 0}

    @property
    def started(self) -> bool:
        """The world frame is fixed (a floor was seen)."""
        return self.T_world_key is not None

    def _floor_fix(self, frame: RecordedFrame, T_world_cam: np.ndarray) -> np.ndarray:
        """``T_world_cam`` levelled on the floor this frame shows near z = 0 (unchanged if none)."""
        config = self.config
        points = sample_points(frame, config.floor_samples, config.depth_max_m, self.rng)
        world = points @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
        near = world[np.abs(world[:, 2]) <= config.floor_correction_band_m]
        if len(near) < config.min_floor_share * len(points):
            return T_world_cam
        plane = fit_plane(near, config.floor_distance_m, self.rng)
        if plane is None:
            return T_world_cam
        normal, offset, inliers = plane
        if normal[2] < 0:
            normal, offset = -normal, -offset
        tilt = math.degrees(math.acos(min(1.0, float(normal[2]))))
        if inliers.sum() < config.min_floor_share * len(points) or tilt > config.floor_correction_tilt_deg:
            return T_world_cam
        self.counts["floor_corrections"] += 1
        return level_on_floor(T_world_cam, normal, offset)

    def _start(self, frame: RecordedFrame) -> np.ndarray | None:
        points = sample_points(frame, self.config.floor_samples, self.config.depth_max_m, self.rng)
        floor = floor_in_camera(points, self.config, self.rng)
        if floor is None:
            self.counts["before_floor"] += 1
            return None
        T_world_cam = world_from_floor(*floor)
        self._make_keyframe(frame, T_world_cam)
        log.info("tracking: world fixed on the floor, camera %.2f m above it", floor[1])
        return T_world_cam

    def _make_keyframe(self, frame: RecordedFrame, T_world_cam: np.ndarray) -> None:
        self.key_vertices = vertex_map(frame, self.config.depth_max_m)
        self.key_normals = normal_map(self.key_vertices)
        self.key_K = np.asarray(frame.K, dtype=np.float64)
        self.T_world_key, self.T_world_last = T_world_cam, T_world_cam
        self.counts["keyframes"] += 1

    def _motion_basis(self, guess: np.ndarray) -> np.ndarray:
        """Columns (6, K) spanning the motions the camera may make from ``guess`` (T_key_cam), as
        left twists about the keyframe (rotation vector first): every rigid motion (K = 6), or when
        level a turn about the vertical and a tilt about the camera's x axis, both through the
        camera, and a shift on the floor (K = 4)."""
        if self.config.motion == "rigid":
            return np.eye(6)
        R_key_world = self.T_world_key[:3, :3].T
        centre = guess[:3, 3]
        turns = [R_key_world[:, 2], guess[:3, 0]]
        return np.column_stack([*(np.concatenate([axis, -np.cross(axis, centre)]) for axis in turns),
                                np.concatenate([np.zeros(3), R_key_world[:, 0]]),
                                np.concatenate([np.zeros(3), R_key_world[:, 1]])])

    def _associate(self, points: np.ndarray, T_key_cam: np.ndarray,
                   reach_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Projective association of camera-frame ``points`` (N, 3) at ``T_key_cam`` with the
        keyframe: the moved points, their keyframe surface points and normals (M, 3) within
        ``reach_m``, and the mask (N,) of those matched."""
        K, vertices, normals = self.key_K, self.key_vertices, self.key_normals
        moved = points @ T_key_cam[:3, :3].T + T_key_cam[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.round(K[0, 0] * moved[:, 0] / moved[:, 2] + K[0, 2])
            v = np.round(K[1, 1] * moved[:, 1] / moved[:, 2] + K[1, 2])
        matched = (moved[:, 2] > 0) & (u >= 0) & (u < vertices.shape[1]) & (v >= 0) & (v < vertices.shape[0])
        u, v = u[matched].astype(int), v[matched].astype(int)
        surface, normal = vertices[v, u], normals[v, u]
        close = (np.abs(normal).sum(axis=1) > 0) & (np.linalg.norm(moved[matched] - surface, axis=1) <= reach_m)
        matched[np.flatnonzero(matched)[~close]] = False
        return moved[matched], surface[close], normal[close], matched

    def _register(self, points: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, float, float]:
        """Projective point-to-plane ICP of camera-frame ``points`` onto the keyframe from ``guess``
        (T_key_cam), solved in the camera's motion subspace as a MAP estimate under the
        constant-velocity prior: (T_key_cam, share of points matched, squared Mahalanobis
        distance of the result from the guess under the prior)."""
        config = self.config
        basis = self._motion_basis(guess)
        turns = np.abs(basis[:3]).sum(axis=0) > 0
        prior = np.diag(np.where(turns, math.radians(config.prior_rotation_deg), config.prior_translation_m) ** -2.0)
        theta = np.zeros(basis.shape[1])
        pose = guess
        for reach, iterations in zip(config.reach_m, config.iterations, strict=True):
            for _ in range(iterations):
                moved, surface, normal, matched = self._associate(points, pose, reach)
                if len(moved) < 6:
                    return pose, 0.0, math.inf
                residual = np.einsum("ij,ij->i", moved - surface, normal)
                rows = np.hstack([np.cross(moved, normal), normal]) @ basis
                weight = np.minimum(1.0, config.huber_m / np.maximum(np.abs(residual), 1e-12))
                scale = 1.0 / (weight.sum() * config.registration_sigma_m ** 2)
                hessian = (rows.T * weight) @ rows * scale + prior
                gradient = (rows.T * weight) @ residual * scale + prior @ theta
                step = -np.linalg.solve(hessian, gradient)
                theta = theta + step
                pose = twist_pose(basis @ theta) @ guess
                if np.abs(step).max() < 1e-6:
                    break
        _, _, _, matched = self._associate(points, pose, config.reach_m[-1])
        return pose, float(matched.mean()), float(theta @ prior @ theta)

    def track(self, frame: RecordedFrame) -> np.ndarray | None:
        """``T_world_cam`` (4, 4) of the next frame; None when it cannot be placed (before the
        floor was first seen, or while the camera is lost)."""
        if not self.started:
            return self._start(frame)
        config = self.config
        guess = np.linalg.inv(self.T_world_key) @ self.T_world_last @ self.velocity  # T_key_cam
        if config.motion == "level":
            guess = np.linalg.inv(self.T_world_key) @ level(self.T_world_key @ guess, self.T_world_key[2, 3])
        points = sample_points(frame, config.samples, config.depth_max_m, self.rng)
        T_key_cam, fitness, surprise = self._register(points, guess)
        if fitness < config.min_fitness or surprise > GATE[config.motion]:
            if self.coasting >= config.max_coasting:
                self.counts["lost"] += 1
                return None
            self.coasting += 1
            self.counts["coasted"] += 1
            T_key_cam = guess
        else:
            self.coasting = 0
            self.counts["tracked"] += 1
        T_world_cam = self.T_world_key @ T_key_cam
        if config.motion == "level":
            T_world_cam = level(T_world_cam, self.T_world_key[2, 3])
        self.velocity = np.linalg.inv(self.T_world_last) @ T_world_cam
        if (np.linalg.norm(T_key_cam[:3, 3]) >= config.keyframe_translation_m
                or rotation_angle_deg(T_key_cam) >= config.keyframe_rotation_deg or fitness < config.keyframe_fitness):
            if config.motion == "rigid":
                T_world_cam = self._floor_fix(frame, T_world_cam)
            self._make_keyframe(frame, T_world_cam)
        else:
            self.T_world_last = T_world_cam
        return T_world_cam
