"""Every topic message of the system, schema v1 (reference: docs/messages.md).

The wire form of each is described in :mod:`common.codec`: a msgpack map with the header keys
(``type``, ``version``, ``robot``, ``scan``, ``stamp``, ``seq``) and one key per field below,
arrays as ``{"dtype", "shape", "data"}`` maps. Field docstrings give units and frames. A later
change adds fields and bumps ``VERSION``; it never changes the meaning of a field silently.
The request/reply pairs of the expert RPCs live in :mod:`common.rpc_messages`.
"""

from __future__ import annotations

from dataclasses import field
from typing import ClassVar

import numpy as np

from common.codec import MAX_COUNTER, WORLD_BOUND_M, Message, array_field, bounded, message, one_of, record
from common.obb import OBB

# ---------------------------------------------------------------- shared records


@record
class RobotPose:
    """The base's planar pose in the world frame."""

    x: float = bounded(0.0, -WORLD_BOUND_M, WORLD_BOUND_M)
    """Metres."""
    y: float = bounded(0.0, -WORLD_BOUND_M, WORLD_BOUND_M)
    """Metres."""
    yaw: float = 0.0
    """Heading about +z, radians (0 = facing +x)."""


@record
class Odometry:
    """Cumulative motion of the base since the scan started."""

    distance_m: float = bounded(0.0, 0.0)
    """Path length travelled, metres."""
    motion_s: float = bounded(0.0, 0.0)
    """Simulated or measured motion time, seconds."""


@record
class Wall:
    """A wall: a vertical plane through a floor edge."""

    p0: np.ndarray = array_field("float64", (2,), check="world")
    """First end on the floor, world x, y (m)."""
    p1: np.ndarray = array_field("float64", (2,), check="world")
    """Second end on the floor, world x, y (m)."""
    height: float = bounded(2.5, 0.0, 100.0)
    """Metres above the floor."""


@record
class Layout:
    """The room layout: floor polygon and walls (paper §4.1)."""

    floor: np.ndarray = array_field("float64", (None, 2), check="world")
    """Floor polygon vertices (N, 2), counter-clockwise, world x, y (m)."""
    floor_z: float = bounded(0.0, -WORLD_BOUND_M, WORLD_BOUND_M)
    """Floor height, world z (m)."""
    walls: list[Wall] = field(default_factory=list)
    """Walls, one per supported floor edge."""


@record
class InstanceLabel:
    """What one label of a frame's instance mask is (labels are per frame and arbitrary)."""

    label: int = bounded(0, 1, 2**31 - 1)
    """The mask value (0 is background)."""
    category: str = ""
    """Predicted category name."""
    score: float = bounded(1.0, 0.0, 1.0)
    """Segmenter confidence."""
    category_scores: dict[str, float] = field(default_factory=dict)
    """The segmenter's distribution over categories (empty: all of it on ``category``)."""


@record
class OccupancyGrid:
    """A 2D occupancy grid on the floor plane (paper §4.1): row = y, column = x."""

    cells: np.ndarray = array_field("uint8", ("H", "W"))
    """0 unknown, 1 free, 2 obstacle (obstacles dilated by the configured radius)."""
    obstacles: np.ndarray = array_field("uint8", ("H", "W"))
    """1 where an obstacle point was seen, undilated (the planner inflates by its own radius)."""
    origin: np.ndarray = array_field("float64", (2,), check="world")
    """World x, y (m) of the corner of cell (0, 0)."""
    resolution: float = bounded(0.05, 1e-3, 10.0)
    """Cell side, metres."""


UNKNOWN, FREE, OBSTACLE = 0, 1, 2
"""Values of :attr:`OccupancyGrid.cells`."""


# ---------------------------------------------------------------- sensing and navigation


@message
class RGBDFrame(Message):
    """One aligned colour + depth frame with its camera pose and optional instance mask."""

    VERSION: ClassVar[int] = 2
    """v2 added ``T_odom_cam``."""

    SIZE_FIELDS: ClassVar[dict[str, str]] = {"H": "height", "W": "width"}

    K: np.ndarray = array_field("float64", (3, 3), default=np.eye(3))
    """Pinhole intrinsics of the colour-aligned depth (pixels)."""
    width: int = bounded(640, 1, 8192)
    """Image width, pixels."""
    height: int = bounded(480, 1, 8192)
    """Image height, pixels."""
    T_world_cam: np.ndarray = array_field("float64", (4, 4), default=np.eye(4), check="rigid_transform")
    """Camera pose in the map frame, OpenCV axes (x right, y down, z forward): capture's estimate,
    the latest localisation correction applied to ``T_odom_cam``; fusion registers the frame to refine it."""
    T_odom_cam: np.ndarray | None = array_field("float64", (4, 4), optional=True, check="rigid_transform")
    """Camera pose in the odometry frame: what the base's odometry (or the recording) says; None:
    the producer has no odometry apart from ``T_world_cam`` (it is taken as the odometry)."""
    color: np.ndarray = array_field("uint8", ("H", "W", 3))
    """RGB, row-major."""
    depth: np.ndarray = array_field("uint16", ("H", "W"))
    """Depth along the optical axis in units of ``depth_scale``; 0 = invalid."""
    depth_scale: float = bounded(0.001, 1e-6, 1.0)
    """Metres per depth unit (0.001 = millimetres)."""
    instance_mask: np.ndarray | None = array_field("int32", ("H", "W"), optional=True)
    """Per-pixel instance label, 0 = none; labels are arbitrary per frame."""
    labels: list[InstanceLabel] = field(default_factory=list)
    """Category and score of each label present in ``instance_mask``."""


@message
class ViewDone(Message):
    """Capture finished view ``iteration``: its frames are out and the base is still."""

    VERSION: ClassVar[int] = 2
    """v2 added ``odom_pose`` and ``T_odom_cam``."""

    iteration: int = bounded(0, 0, MAX_COUNTER)
    """The view's number, that of the NavGoal it answers (0 = the first view, in place)."""
    pose: RobotPose = field(default_factory=RobotPose)
    """Pose of the base at the view, map frame (capture's estimate)."""
    T_world_cam: np.ndarray = array_field("float64", (4, 4), default=np.eye(4), check="rigid_transform")
    """Camera pose at the view, map frame (capture's estimate)."""
    odom_pose: RobotPose | None = None
    """Pose of the base at the view by its odometry (odometry frame); None: ``pose`` is the odometry."""
    T_odom_cam: np.ndarray | None = array_field("float64", (4, 4), optional=True, check="rigid_transform")
    """Camera pose at the view by odometry; None: ``T_world_cam`` is the odometry."""
    first_seq: int = bounded(0, 0, MAX_COUNTER)
    """Sequence number of the first RGBDFrame of this view."""
    last_seq: int = bounded(0, 0, MAX_COUNTER)
    """Sequence number of the last RGBDFrame of this view."""
    odometry: Odometry = field(default_factory=Odometry)
    """Cumulative odometry of the scan at the view."""


@message
class NavGoal(Message):
    """Where the planner wants the next view taken."""

    iteration: int = bounded(0, 0, MAX_COUNTER)
    """The view this goal asks for (k + 1 after scene state k; 0 = capture in place)."""
    target: RobotPose = field(default_factory=RobotPose)
    """Pose of the base to take the view from."""
    camera_pitch: float = bounded(0.0, -1.6, 1.6)
    """Camera tilt, radians; positive looks down."""
    path: np.ndarray = array_field("float64", (None, 2), check="world")
    """Waypoints (N, 2) world x, y (m) from the current pose to the target."""
    reason: str = ""
    """Why this view (e.g. "initial", "frontier", "object", "relation")."""


@message
class NavStatus(Message):
    """Progress of the base toward a goal."""

    VERSION: ClassVar[int] = 3
    """v2 added ``last_view``, v3 ``odom_pose``."""

    iteration: int = bounded(0, 0, MAX_COUNTER)
    """The goal this reports on."""
    state: str = one_of("moving", "reached", "failed")
    """Under way, arrived, or stopped short (before a collision)."""
    pose: RobotPose = field(default_factory=RobotPose)
    """Pose of the base now, map frame (capture's estimate)."""
    odom_pose: RobotPose | None = None
    """Pose of the base now by its odometry; None: ``pose`` is the odometry."""
    odometry: Odometry = field(default_factory=Odometry)
    """Cumulative odometry of the scan now."""
    detail: str = ""
    """Human-readable reason when failed."""
    last_view: bool = False
    """The camera has nothing more to show after this view (a recording's end): the scan ends with it."""


# ---------------------------------------------------------------- scene state


@record
class ObjectState:
    """One tracked object instance: its fused partial cloud and category votes."""

    id: int = bounded(0, 0, MAX_COUNTER)
    """Fusion's instance id, stable across views."""
    category_scores: dict[str, float] = field(default_factory=dict)
    """Accumulated category votes, normalised to sum 1."""
    points: np.ndarray = array_field("float32", (None, 3), check="world")
    """Fused partial cloud (N, 3), world frame (m)."""
    version: int = bounded(0, 0, MAX_COUNTER)
    """Changes whenever the cloud changes materially (downstream caches by it)."""
    n_frames: int = bounded(0, 0, MAX_COUNTER)
    """Frames the object was observed in."""


@message
class SceneState(Message):
    """Fusion's memory after view ``iteration``: grid, layout, and every object's partial scan."""

    iteration: int = bounded(0, 0, MAX_COUNTER)
    """The last view fused."""
    grid: OccupancyGrid = field(default_factory=OccupancyGrid)
    """The 2D occupancy grid of everything seen so far."""
    layout: Layout = field(default_factory=Layout)
    """The estimated room layout."""
    objects: list[ObjectState] = field(default_factory=list)
    """Every tracked object."""
    robot_pose: RobotPose = field(default_factory=RobotPose)
    """Last pose of the base."""
    bytes_held: int = bounded(0, 0)
    """Memory fusion holds for the scene (bytes)."""


# ---------------------------------------------------------------- recomposition


@record
class Candidate:
    """A runner-up retrieval candidate."""

    cad_id: str = ""
    """Catalog model id."""
    score: float = 0.0
    """Matching score, higher is better."""


@record
class PlacedObject:
    """One object of the recomposition: a catalog model placed with a 9-DoF pose."""

    id: int = bounded(0, 0, MAX_COUNTER)
    """Fusion's instance id of the object."""
    category: str = ""
    """Category of the retrieved model."""
    cad_id: str = ""
    """Catalog model id."""
    translation: np.ndarray = array_field("float64", (3,), check="world")
    """World position of the model's canonical origin (m)."""
    rotation: np.ndarray = array_field("float64", (4,), default=(1.0, 0.0, 0.0, 0.0), check="unit_quaternion")
    """Quaternion (w, x, y, z)."""
    scale: np.ndarray = array_field("float64", (3,), default=(1.0, 1.0, 1.0), check="positive")
    """Multiplies the canonical extents."""
    obb: OBB = field(default_factory=OBB)
    """The refined box the model was fitted to."""
    estimate: OBB | None = None
    """The pose expert's box, before the relation-guided optimisation; None outside a Recomposition
    (a retrieval's reply) and in one recorded before v2."""
    score: float = 0.0
    """Retrieval score of the chosen model, higher is better."""
    candidates: list[Candidate] = field(default_factory=list)
    """Runner-up models, best first."""


@record
class Relations:
    """Relations of the recomposition (paper §4.3)."""

    support: np.ndarray = array_field("int64", (None, 2))
    """(M, 2) pairs (child id, parent id); parent -1 is the floor."""
    object_ids: np.ndarray = array_field("int64", ("K",))
    """Order of the rows and columns of ``correlation``."""
    correlation: np.ndarray = array_field("float32", ("K", "K"))
    """Pairwise correlation confidence in [0, 1]."""


@message
class Recomposition(Message):
    """The CAD scene after view ``iteration``."""

    VERSION: ClassVar[int] = 2
    """v2 added ``PlacedObject.estimate``."""

    iteration: int = bounded(0, 0, MAX_COUNTER)
    """The scene state it was made from."""
    layout: Layout = field(default_factory=Layout)
    """The room layout (fusion's estimate)."""
    objects: list[PlacedObject] = field(default_factory=list)
    """One placed model per object with a retrieval so far."""
    relations: Relations = field(default_factory=Relations)
    """Support pairs and correlations of the objects."""


@record
class ViewCandidate:
    """A candidate next view of the NBV search."""

    target: RobotPose = field(default_factory=RobotPose)
    """Pose of the base to take the view from."""
    camera_pitch: float = 0.0
    """Camera tilt, radians; positive looks down."""
    heat: float = 0.0
    """Heat of its candidate point (Eq. 14)."""
    cost: float = 0.0
    """Travel cost (m); infinity is sent as -1 (unreachable)."""


@message
class Interest(Message):
    """What the planner found interesting at ``iteration`` and which view it chose (paper §5)."""

    iteration: int = bounded(0, 0, MAX_COUNTER)
    """The scene state it was computed from."""
    frontier_points: np.ndarray = array_field("float32", (None, 3), check="world")
    """Frontier points (N, 3) on the floor, world frame (m)."""
    object_points: np.ndarray = array_field("float32", (None, 3), check="world")
    """Object points (N, 3), world frame (m)."""
    relation_points: np.ndarray = array_field("float32", (None, 3), check="world")
    """Relation points (N, 3), world frame (m)."""
    heat_voxels: np.ndarray = array_field("float32", ("V", 3), check="world")
    """Centres (V, 3) of the voxels with non-zero heat."""
    heat: np.ndarray = array_field("float32", ("V",))
    """Their heat values."""
    candidates: list[ViewCandidate] = field(default_factory=list)
    """The candidate views considered."""
    chosen: int = bounded(-1, -1, MAX_COUNTER)
    """Index into ``candidates``, -1 when none was chosen."""


@message
class LocalisationCorrection(Message):
    """Where the odometry frame sits in the map, after fusion registered view ``iteration``."""

    iteration: int = bounded(0, 0, MAX_COUNTER)
    """The view whose frames were registered."""
    T_map_odom: np.ndarray = array_field("float64", (4, 4), default=np.eye(4), check="rigid_transform")
    """The correction: map pose = ``T_map_odom`` @ odometry pose. Capture applies its inverse to goals."""
    T_map_cam: np.ndarray = array_field("float64", (4, 4), default=np.eye(4), check="rigid_transform")
    """The view's last frame's camera pose as fusion integrated it (map frame)."""
    T_odom_cam: np.ndarray = array_field("float64", (4, 4), default=np.eye(4), check="rigid_transform")
    """The same frame's pose by odometry."""
    accepted: bool = False
    """Whether that frame's registration was accepted (else odometry, with the previous correction, was kept)."""
    fitness: float = bounded(0.0, 0.0, 1.0)
    """Fraction of the frame's points with a map correspondence."""
    rmse_m: float = bounded(0.0, 0.0)
    """RMS point-to-plane residual of those correspondences, metres."""
    reason: str = ""
    """Why the registration was rejected, or "" (accepted), or "first view" (nothing to register to)."""


# ---------------------------------------------------------------- operator control


OPERATOR_COMMANDS = ("start", "pause", "resume", "stop")
"""``recompose scan start|pause|resume|stop``: let the base move, hold it, let it move again, end the scan."""


@message
class OperatorCommand(Message):
    """An operator's order to one robot's scan, whatever its scan id (``recompose scan ...``)."""

    command: str = one_of(*OPERATOR_COMMANDS)
    """start: the base may move (until then it holds, when capture requires a start); pause: stop
    the base and hold it; resume: move again (also after a released e-stop); stop: stop the base
    and end the scan (the planner publishes ScanDone)."""
    reason: str = ""
    """Who or why, for the logs."""
    id: str = ""
    """Chosen by the sender (e.g. a UUID), echoed in the OperatorState that answers it."""


@message
class OperatorState(Message):
    """Whether capture lets the base move, and why not: published on every change and in answer to
    every OperatorCommand (the command's acknowledgement)."""

    state: str = one_of("running", "waiting", "paused", "stopped")
    """running: moves allowed; waiting: held by something else than the operator (no start yet,
    e-stop, a silent planner); paused; stopped (for good: by the operator, or capture shutting down)."""
    holds: list[str] = field(default_factory=list)
    """Every reason motion is held now ("not started", "paused", "e-stop", "planner silent",
    "stopped", "shutting down"); empty when running."""
    answered: str = ""
    """The command this state answers ("" when published for a change)."""
    answered_id: str = ""
    """That command's ``id``, so the commanding client knows its own answer."""


@message
class Heartbeat(Message):
    """The planner is alive: published from a thread of its own every ``period_s``; capture stops
    the base when they stop coming during a move (docs/operator.md)."""

    period_s: float = bounded(0.1, 0.001, 60.0)
    """Seconds between heartbeats."""


@message
class ScanDone(Message):
    """The scan is over."""

    iterations: int = bounded(0, 0, MAX_COUNTER)
    """Views taken (goal 0 included)."""
    reason: str = ""
    """E.g. "no candidate view", "view budget spent"."""


@message
class Health(Message):
    """A service's vital signs, published every few seconds."""

    service: str = ""
    """Service name."""
    instance: str = ""
    """Instance or worker id."""
    counters: dict[str, int] = field(default_factory=dict)
    """received, rejected, published, errors, ..."""
    latency_ms_p50: float = bounded(0.0, 0.0)
    """Median handling time of the last deliveries, milliseconds."""
    latency_ms_p99: float = bounded(0.0, 0.0)
    """99th percentile of the same, milliseconds."""
    rss_mb: float = bounded(0.0, 0.0)
    """Resident memory of the process, MiB."""
    pss_mb: float = bounded(0.0, 0.0)
    """Proportional set size (shared pages split among their users), MiB."""
    uptime_s: float = bounded(0.0, 0.0)
    """Seconds since the service started."""
