"""What the live viewer draws: the scan loop's messages as rerun entities (docs/viewer.md).

:class:`SceneLogger` takes decoded messages (RGBDFrame, SceneState, Recomposition, Interest,
NavGoal, NavStatus, ViewDone, ScanDone) and logs each as entities under ``world``, the map frame
with z up, on two timelines: ``stamp`` (the message's header stamp) and ``iteration`` (the loop
iteration it belongs to; a frame belongs to the goal it was taken for). Its cost stays bounded:
frames are logged downscaled with JPEG colour, object clouds decimated and logged again only when
fusion's version of them changes, heat voxels capped, and each catalog mesh sent once per object.
It reads the messages and, for the models' meshes and boxes, the CAD catalog; never the
simulator's ground truth.
"""

from __future__ import annotations

import colorsys
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from common.catalog import Catalog, CatalogNotFound, CatalogOutdated
from common.geometry import camera_pose
from common.messages import (
    FREE,
    OBSTACLE,
    UNKNOWN,
    Interest,
    Layout,
    Message,
    NavGoal,
    NavStatus,
    OccupancyGrid,
    PlacedObject,
    Recomposition,
    RGBDFrame,
    RobotPose,
    ScanDone,
    SceneState,
    ViewDone,
)
from services.recorder.exports import category_colour

log = logging.getLogger(__name__)

WORLD = "world"
CAMERA = "world/camera"
"""The latest logged frame's camera: its pose and pinhole; ``rgb`` and ``depth`` below it."""
COLOUR = f"{CAMERA}/rgb"
DEPTH = f"{CAMERA}/depth"
OCCUPANCY = "world/scene/occupancy"
FLOOR = "world/scene/floor"
WALLS = "world/scene/walls"
CLOUDS = "world/scene/objects"
"""One fused object cloud per fusion instance id, ``world/scene/objects/<id>``."""
MODELS = "world/recomposition"
"""One placed model per object, ``world/recomposition/<id>`` (its box) and ``.../<id>/model`` (its mesh)."""
HEAT = "world/planner/heat"
INTEREST_POINTS = {"frontier_points": "world/planner/frontier_points", "object_points": "world/planner/object_points",
                   "relation_points": "world/planner/relation_points"}
"""Interest field -> entity of its points."""
CANDIDATES = "world/planner/candidates"
CHOSEN = "world/planner/chosen"
PLANNED_PATH = "world/planner/path"
GOAL = "world/goal"
"""The next view's camera: the goal's pose, pitch and the latest frame's intrinsics (a frustum)."""
DRIVEN = "world/robot/path"
VIEWS = "world/robot/views"
EVENTS = "events"
"""Text log of goals and the scan's end."""

OCCUPANCY_BELOW_FLOOR_M = 0.01
"""The occupancy grid is drawn this far below the floor, so the floor outline and clouds show over it."""
PATH_Z_M = 0.03
"""Height at which paths, candidates and views are drawn above the floor, metres."""
ARROW_M = 0.3
"""Length of a candidate view's heading arrow, metres."""
FRUSTUM_DEPTH_M = 0.4
"""How deep the camera and goal frustums are drawn, metres."""
HEAT_RADIUS_M = 0.03
"""Radius of a drawn heat voxel, metres."""
POINT_RADIUS_M = 0.008
"""Radius of a drawn object-cloud point, metres."""
ROS_MAP_VALUES = np.array([255, 0, 100], dtype=np.uint8)
"""Occupancy cell (unknown, free, obstacle) -> the ROS nav_msgs/OccupancyGrid value rerun's RvizMap colormap reads."""
INTEREST_COLOURS = {"frontier_points": (80, 160, 255), "object_points": (255, 170, 0),
                    "relation_points": (200, 80, 255)}
WALL_COLOUR, FLOOR_COLOUR = (140, 110, 90), (60, 170, 90)
PLANNED_COLOUR, DRIVEN_COLOUR = (230, 60, 60), (40, 90, 230)
CHOSEN_COLOUR, UNREACHABLE_COLOUR = (40, 200, 80), (120, 120, 120)


@dataclass
class LogConfig:
    """How much of each message the viewer logs (its cost, docs/viewer.md)."""

    frame_downscale: int = 2
    """Frames are logged at 1/n of their width and height (every n-th pixel: nearest, so depth stays true)."""
    jpeg_quality: int = 80
    """JPEG quality of the logged colour images (1-100)."""
    max_cloud_points: int = 2000
    """Most points logged per object cloud, evenly strided through fusion's cloud."""
    max_heat_voxels: int = 4000
    """Most heat voxels logged per interest map, the hottest first."""
    meshes: bool = True
    """Log each placed model's catalog mesh besides its box (when the catalog has it)."""
    catalog: str | None = None
    """Catalog root for the models' meshes and boxes; None: the default cache dir. Without a
    catalog, each object is drawn as the box its model was fitted to."""
    path_step_m: float = 0.02
    """A driven-path point closer than this to the previous one is not added, metres."""


def decimate(points: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` rows of ``points`` (N, 3), evenly strided in stored order: rows
    ``floor(i * N / max_points)``. Deterministic, so a cloud logged twice looks the same."""
    if max_points < 1:
        raise ValueError(f"max_points: expected >= 1, got {max_points}")
    if len(points) <= max_points:
        return points
    return points[(np.arange(max_points) * len(points)) // max_points]


def instance_colour(instance_id: int) -> np.ndarray:
    """RGB uint8 (3,) of a fusion instance: golden-ratio hue steps, so neighbouring ids differ."""
    hue = (instance_id * 0.618033988749895) % 1.0
    return np.array([round(255 * c) for c in colorsys.hsv_to_rgb(hue, 0.75, 0.95)], dtype=np.uint8)


def heat_colours(heat: np.ndarray) -> np.ndarray:
    """RGB uint8 (N, 3) of heat values (N,): blue (coolest) to red (hottest), scaled to their range."""
    heat = np.asarray(heat, dtype=np.float64)
    if heat.size == 0:
        return np.zeros((0, 3), dtype=np.uint8)
    span = float(heat.max() - heat.min())
    level = (heat - heat.min()) / span if span > 0 else np.ones_like(heat)
    return np.stack([255 * level, 60 * (1 - np.abs(2 * level - 1)), 255 * (1 - level)], axis=1).astype(np.uint8)


def occupancy_values(grid: OccupancyGrid) -> np.ndarray:
    """(H, W) uint8 ROS occupancy values of a grid (255 unknown, 0 free, 100 obstacle)."""
    cells = np.asarray(grid.cells)
    values = np.full(cells.shape, ROS_MAP_VALUES[UNKNOWN], dtype=np.uint8)
    values[cells == FREE] = ROS_MAP_VALUES[FREE]
    values[cells == OBSTACLE] = ROS_MAP_VALUES[OBSTACLE]
    return values


def wall_outlines(layout: Layout) -> list[np.ndarray]:
    """Each wall as a closed (5, 3) outline: its floor edge, up to its height, and back."""
    outlines = []
    for wall in layout.walls:
        bottom = layout.floor_z
        top = bottom + wall.height
        (x0, y0), (x1, y1) = wall.p0, wall.p1
        outlines.append(np.array([[x0, y0, bottom], [x1, y1, bottom], [x1, y1, top], [x0, y0, top],
                                  [x0, y0, bottom]]))
    return outlines


def xyzw(quaternion_wxyz: np.ndarray) -> rr.Quaternion:
    """Our (w, x, y, z) quaternion as rerun's (x, y, z, w)."""
    w, x, y, z = np.asarray(quaternion_wxyz, dtype=np.float64)
    return rr.Quaternion(xyzw=[x, y, z, w])


class SceneLogger:
    """Logs one scan's messages to a rerun recording (module docstring)."""

    def __init__(self, recording: rr.RecordingStream, config: LogConfig | None = None):
        self.recording = recording
        self.config = config or LogConfig()
        config = self.config
        if config.frame_downscale < 1 or not 1 <= config.jpeg_quality <= 100 or config.max_cloud_points < 1 \
                or config.max_heat_voxels < 0:
            raise ValueError(f"expected frame_downscale >= 1, jpeg_quality in 1-100, max_cloud_points >= 1 and "
                             f"max_heat_voxels >= 0, got {config.frame_downscale}, {config.jpeg_quality}, "
                             f"{config.max_cloud_points} and {config.max_heat_voxels}")
        self.catalog = self._open_catalog(self.config.catalog)
        self._meshes: dict[str, rr.Mesh3D] = {}
        self.recording.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.iteration = 0
        """The loop iteration frames and statuses belong to: that of the latest goal or view."""
        self._cloud_versions: dict[int, int] = {}
        """Object id -> the version of its logged cloud."""
        self._placed: set[int] = set()
        """Ids of the objects of the latest recomposition."""
        self._model_ids: dict[int, str] = {}
        """Object id -> the cad id whose mesh is logged for it."""
        self._driven: list[np.ndarray] = []
        self._views: dict[int, np.ndarray] = {}
        self._camera: tuple[np.ndarray, tuple[int, int], float] | None = None
        """The latest frame's logged intrinsics, resolution and camera height: what a goal's frustum uses."""

    @staticmethod
    def _open_catalog(root: str | None) -> Catalog | None:
        try:
            return Catalog.load(Path(root).expanduser() if root else None)
        except (CatalogNotFound, CatalogOutdated) as error:
            log.info("viewer: no catalog (%s); objects are drawn as their fitted boxes", error)
            return None

    def log(self, msg: Message) -> None:
        """Log one decoded message of the scan (any other type is a TypeError)."""
        handler = {RGBDFrame: self.log_frame, SceneState: self.log_scene_state, Recomposition: self.log_recomposition,
                   Interest: self.log_interest, NavGoal: self.log_goal, NavStatus: self.log_status,
                   ViewDone: self.log_view, ScanDone: self.log_done}.get(type(msg))
        if handler is None:
            raise TypeError(f"the viewer logs no {type(msg).__name__}")
        handler(msg)

    def _at(self, msg: Message, iteration: int) -> None:
        self.recording.set_time("stamp", timestamp=msg.header.stamp)
        self.recording.set_time("iteration", sequence=iteration)

    def log_frame(self, frame: RGBDFrame) -> None:
        """The camera at its pose ``T_world_cam`` with its pinhole, colour and depth, downscaled."""
        self._at(frame, self.iteration)
        step = self.config.frame_downscale
        colour, depth = frame.color[::step, ::step], frame.depth[::step, ::step]
        intrinsics = np.asarray(frame.K, dtype=np.float64).copy()
        intrinsics[:2] /= step
        resolution = (colour.shape[1], colour.shape[0])
        pose = np.asarray(frame.T_world_cam)
        self._camera = (intrinsics, resolution, float(pose[2, 3]))
        self.recording.log(CAMERA, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]),
                           rr.Pinhole(image_from_camera=intrinsics, resolution=resolution,
                                      camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=FRUSTUM_DEPTH_M))
        self.recording.log(COLOUR, rr.Image(np.ascontiguousarray(colour)).compress(jpeg_quality=self.config.jpeg_quality))
        self.recording.log(DEPTH, rr.DepthImage(np.ascontiguousarray(depth), meter=1.0 / frame.depth_scale))

    def log_scene_state(self, state: SceneState) -> None:
        """The occupancy grid, the layout, and every object's fused cloud whose version changed."""
        self._at(state, state.iteration)
        grid = state.grid
        height, width = grid.cells.shape
        if height and width:
            self.recording.log(OCCUPANCY, rr.GridMap(
                data=occupancy_values(grid).tobytes(),
                format=rr.components.ImageFormat(width=width, height=height, color_model="L", channel_datatype="U8"),
                cell_size=grid.resolution, colormap=rr.components.Colormap.RvizMap,
                translation=[grid.origin[0], grid.origin[1], state.layout.floor_z - OCCUPANCY_BELOW_FLOOR_M]))
        self._log_layout(state.layout)
        seen = set()
        for obj in state.objects:
            seen.add(obj.id)
            if self._cloud_versions.get(obj.id) == obj.version:
                continue
            self._cloud_versions[obj.id] = obj.version
            self.recording.log(f"{CLOUDS}/{obj.id}", rr.Points3D(
                decimate(np.asarray(obj.points), self.config.max_cloud_points),
                colors=instance_colour(obj.id), radii=POINT_RADIUS_M))
        for gone in set(self._cloud_versions) - seen:
            del self._cloud_versions[gone]
            self.recording.log(f"{CLOUDS}/{gone}", rr.Clear(recursive=True))

    def _log_layout(self, layout: Layout) -> None:
        floor = np.asarray(layout.floor)
        if len(floor) >= 2:
            closed = np.vstack([floor, floor[:1]])
            self.recording.log(FLOOR, rr.LineStrips3D([np.column_stack([closed, np.full(len(closed), layout.floor_z)])],
                                                      colors=FLOOR_COLOUR))
        self.recording.log(WALLS, rr.LineStrips3D(wall_outlines(layout), colors=WALL_COLOUR))

    def model_box(self, placed: PlacedObject) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre (3,), rotation (w, x, y, z) and half sizes (3,) of an object's drawn box: its
        catalog model's bounding box at its pose (translation, rotation, scale x extents), or the
        box the model was fitted to when the catalog lacks the model."""
        if self.catalog is not None:
            try:
                extents = np.asarray(self.catalog.get(placed.cad_id).extents)
            except KeyError:
                pass
            else:
                return np.asarray(placed.translation), np.asarray(placed.rotation), extents * placed.scale / 2
        box = placed.obb
        return np.asarray(box.center), np.asarray(box.rotation), np.asarray(box.extents) / 2

    def log_recomposition(self, recomposition: Recomposition) -> None:
        """Each placed model as a box in its category's colour, labelled, with its mesh where the
        catalog has it; the layout; objects no longer placed are cleared."""
        self._at(recomposition, recomposition.iteration)
        self._log_layout(recomposition.layout)
        placed_ids = set()
        for placed in recomposition.objects:
            placed_ids.add(placed.id)
            colour = category_colour(placed.category)[:3]
            centre, rotation, half_sizes = self.model_box(placed)
            self.recording.log(f"{MODELS}/{placed.id}", rr.Boxes3D(
                centers=[centre], half_sizes=[half_sizes], quaternions=[xyzw(rotation)], colors=[colour],
                labels=[f"{placed.category} #{placed.id}"]))
            self._log_model(placed, colour)
        for gone in self._placed - placed_ids:
            self._model_ids.pop(gone, None)
            self.recording.log(f"{MODELS}/{gone}", rr.Clear(recursive=True))
        self._placed = placed_ids

    def _log_model(self, placed: PlacedObject, colour: np.ndarray) -> None:
        """The placed model's mesh at its pose (translation, rotation, scale): the mesh logged once
        per object and cad id, the pose every time; cleared when its model has no mesh."""
        model = f"{MODELS}/{placed.id}/model"
        mesh = self._mesh(placed.cad_id, colour) if self.config.meshes else None
        if mesh is None:
            if self._model_ids.pop(placed.id, None) is not None:
                self.recording.log(model, rr.Clear(recursive=True))
            return
        self.recording.log(model, rr.Transform3D(translation=placed.translation, quaternion=xyzw(placed.rotation),
                                                 scale=placed.scale))
        if self._model_ids.get(placed.id) != placed.cad_id:
            self._model_ids[placed.id] = placed.cad_id
            self.recording.log(model, mesh)

    def _mesh(self, cad_id: str, colour: np.ndarray) -> rr.Mesh3D | None:
        """The catalog model's mesh in its canonical frame, tinted ``colour``; None if the catalog lacks it."""
        if self.catalog is None:
            return None
        if cad_id not in self._meshes:
            try:
                mesh = self.catalog.mesh(cad_id)
            except KeyError:
                return None
            self._meshes[cad_id] = rr.Mesh3D(vertex_positions=np.asarray(mesh.vertices, dtype=np.float32),
                                             triangle_indices=np.asarray(mesh.faces, dtype=np.uint32),
                                             vertex_normals=np.asarray(mesh.vertex_normals, dtype=np.float32),
                                             albedo_factor=[*colour, 255])
        return self._meshes[cad_id]

    def log_interest(self, interest: Interest) -> None:
        """The planner's heat voxels (the hottest ``max_heat_voxels``), its interest points, and its
        candidate views as heading arrows coloured by heat (grey: unreachable), the chosen one green."""
        self._at(interest, interest.iteration)
        heat = np.asarray(interest.heat)
        hottest = np.argsort(-heat, kind="stable")[: self.config.max_heat_voxels]
        self.recording.log(HEAT, rr.Points3D(np.asarray(interest.heat_voxels)[hottest], colors=heat_colours(heat[hottest]),
                                             radii=HEAT_RADIUS_M))
        for name, path in INTEREST_POINTS.items():
            self.recording.log(path, rr.Points3D(np.asarray(getattr(interest, name)), colors=INTEREST_COLOURS[name],
                                                 radii=0.02))
        candidates = interest.candidates
        origins = np.array([[c.target.x, c.target.y, PATH_Z_M] for c in candidates]).reshape(-1, 3)
        headings = np.array([[np.cos(c.target.yaw), np.sin(c.target.yaw), 0.0] for c in candidates]).reshape(-1, 3)
        colours = heat_colours(np.array([c.heat for c in candidates]))
        colours[np.array([c.cost < 0 for c in candidates], dtype=bool)] = UNREACHABLE_COLOUR
        self.recording.log(CANDIDATES, rr.Arrows3D(origins=origins, vectors=ARROW_M * headings, colors=colours))
        if 0 <= interest.chosen < len(candidates):
            chosen = candidates[interest.chosen]
            self.recording.log(CHOSEN, rr.Arrows3D(
                origins=origins[interest.chosen], vectors=1.5 * ARROW_M * headings[interest.chosen],
                colors=CHOSEN_COLOUR, radii=0.02, labels=f"chosen: heat {chosen.heat:.2f}, {chosen.cost:.1f} m"))
        else:
            self.recording.log(CHOSEN, rr.Clear(recursive=False))

    def log_goal(self, goal: NavGoal) -> None:
        """The planned path, and the goal's camera frustum at the camera's height (once a frame told it)."""
        self.iteration = goal.iteration
        self._at(goal, goal.iteration)
        path = np.asarray(goal.path)
        self.recording.log(PLANNED_PATH, rr.LineStrips3D([np.column_stack([path, np.full(len(path), PATH_Z_M)])],
                                                         colors=PLANNED_COLOUR))
        self.recording.log(EVENTS, rr.TextLog(f"goal {goal.iteration}: {goal.reason or 'no reason given'} -> "
                                              f"({goal.target.x:.2f}, {goal.target.y:.2f}) m, yaw "
                                              f"{np.degrees(goal.target.yaw):.0f} deg"))
        if self._camera is None:
            return
        intrinsics, resolution, height = self._camera
        pose = camera_pose(np.array([goal.target.x, goal.target.y, height]), goal.target.yaw, goal.camera_pitch)
        self.recording.log(GOAL, rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]),
                           rr.Pinhole(image_from_camera=intrinsics, resolution=resolution,
                                      camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=FRUSTUM_DEPTH_M,
                                      color=CHOSEN_COLOUR))

    def _drive_to(self, pose: RobotPose) -> None:
        point = np.array([pose.x, pose.y, PATH_Z_M])
        if self._driven and np.linalg.norm(point - self._driven[-1]) < self.config.path_step_m:
            return
        self._driven.append(point)
        self.recording.log(DRIVEN, rr.LineStrips3D([np.array(self._driven)], colors=DRIVEN_COLOUR))

    def log_status(self, status: NavStatus) -> None:
        """The base's pose extends the driven path."""
        self._at(status, status.iteration)
        self._drive_to(status.pose)

    def log_view(self, view: ViewDone) -> None:
        """The view's camera position among the views, labelled with its number; the driven path."""
        self.iteration = view.iteration
        self._at(view, view.iteration)
        self._drive_to(view.pose)
        self._views[view.iteration] = np.asarray(view.T_world_cam)[:3, 3]
        order = sorted(self._views)
        self.recording.log(VIEWS, rr.Points3D([self._views[k] for k in order], labels=[f"view {k}" for k in order],
                                              colors=DRIVEN_COLOUR, radii=0.03))

    def log_done(self, done: ScanDone) -> None:
        """The scan's end, in the text log."""
        self._at(done, self.iteration)
        self.recording.log(EVENTS, rr.TextLog(f"scan done after {done.iterations} views: {done.reason}",
                                              level=rr.TextLogLevel.INFO))
