"""Scene fusion: frames in, the scene state of every view out (paper §3, §4.1; docs/architecture.md).

:class:`SceneFusion` composes the per-frame work (intake, object association and fusion,
occupancy evidence, the optional dense TSDF) and the per-view work (object cleaning and
re-association, the robot's footprint, the layout), and turns its memory into the
:class:`common.messages.SceneState` the planner consumes. A rejected frame raises
:class:`services.fusion.intake.FrameRejected` before anything is changed. It remembers which
frames it integrated in the current view and the last one (:func:`frame_identity`), so that a
copy of one of them — capture sends a view's frames again when its answer or its view was lost —
can be told from a new frame (:meth:`SceneFusion.holds`) and kept from counting twice. It is plain
Python, testable without Zenoh; :mod:`services.fusion.service` wires it to the bus.
"""

from __future__ import annotations

import hashlib
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from common.codec import decode, encode
from common.map_frame import MapFrame
from common.messages import (
    Layout,
    LocalisationCorrection,
    ObjectState,
    RGBDFrame,
    RobotPose,
    SceneState,
    ViewDone,
)
from services.fusion.dense import DenseConfig, DenseTSDF
from services.fusion.intake import IntakeConfig, check_frame, observe
from services.fusion.layout import GridLayers, LayoutConfig, estimate_layout
from services.fusion.localisation import LocalisationConfig, Localiser, Registration
from services.fusion.objects import ObjectConfig, ObjectTracker
from services.fusion.occupancy import OccupancyConfig, OccupancyMap
from services.fusion.segmentation import FusionSegmentationConfig


@dataclass
class FusionConfig:
    """The fusion service's config: its algorithms' configs and its checkpoints."""

    intake: IntakeConfig = field(default_factory=IntakeConfig)
    """Frame checks and back-projection density."""
    localisation: LocalisationConfig = field(default_factory=LocalisationConfig)
    """Frame-to-map registration: the correction of odometry's drift."""
    objects: ObjectConfig = field(default_factory=ObjectConfig)
    """Object association, fusion and per-view cleaning."""
    occupancy: OccupancyConfig = field(default_factory=OccupancyConfig)
    """The 2D occupancy grid."""
    layout: LayoutConfig = field(default_factory=LayoutConfig)
    """Layout estimation."""
    dense: bool = False
    """Dense mode: also integrate a TSDF of the room (the coverage baseline, paper Table 2)."""
    tsdf: DenseConfig = field(default_factory=DenseConfig)
    """The dense TSDF, in dense mode."""
    checkpoint: bool = True
    """Checkpoint after every view and restore on start (the service)."""
    checkpoint_dir: str = ""
    """Checkpoint root; "" = ``$RECOMPOSE_CACHE/state`` or ``~/.cache/recompose/state``."""
    view_wait_s: float = 2.0
    """How long a ViewDone waits for the last frames of its view after the latest frame fusion
    integrated (the service), seconds."""
    announce_delay_s: float = 1.0
    """A fusion that restored its checkpoint publishes the restored state once, this long after it
    started (the planner learns that a view in progress was lost, the service), seconds."""
    checkpoint_retry_s: float = 1.0
    """A checkpoint that could not be written (a full disk) is tried again this often, seconds."""
    frozen_after_s: float = 15.0
    """A loop that stood still this long (the process frozen by SIGSTOP or a starved host; its
    session's lease may have run out and what was published meanwhile is lost) announces its
    latest state when it runs again, so the planner retakes a view it lacks at once, seconds (longer
    than an expert call may hold the loop: segmentation.timeout_s)."""
    frozen_announce_wait_s: float = 20.0
    """After such a freeze, the announcement waits until the planner can be heard (its liveliness
    token answers a query through the router: a session whose lease ran out has reconnected), at
    most this long, seconds: an announcement made on the dead session is lost, and the planner
    then waits for its state watchdog."""
    segmentation: FusionSegmentationConfig = field(default_factory=FusionSegmentationConfig)
    """Masks from the segmentation expert for frames that carry none (the service)."""


def frame_identity(frame: RGBDFrame) -> bytes:
    """What tells ``frame`` from every other frame: a 16-byte digest of its depth image and its
    odometry pose (``T_world_cam`` when it has no ``T_odom_cam``). A copy sent again has the
    identity of the first (capture sends the frames as they were captured; a mask added since and
    the map estimate, which a later correction changes, do not count)."""
    pose = frame.T_world_cam if frame.T_odom_cam is None else frame.T_odom_cam
    digest = hashlib.blake2b(np.ascontiguousarray(pose, dtype=np.float64), digest_size=16)
    digest.update(np.ascontiguousarray(frame.depth))  # hashed in place (its buffer), not copied
    return digest.digest()


class SceneFusion:
    """The memory of one robot's scan."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = config or FusionConfig()
        self.tracker = ObjectTracker(self.config.objects)
        self.localiser = Localiser(self.config.localisation, self.config.intake)
        self.occupancy = OccupancyMap(self.config.occupancy)
        self.dense = DenseTSDF(self.config.tsdf) if self.config.dense else None
        self.n_frames = 0
        """Frames integrated so far."""
        self.stage_seconds: Counter[str] = Counter()
        """Seconds spent per stage since start, not checkpointed: per frame intake, objects, grid,
        dense; per view clean (object cleaning, merge, split), layout, state."""
        self.latest: SceneState | None = None
        """The state published after the last view, None before the first."""
        self.view_frames: dict[bytes, bool] = {}
        """Identities (:func:`frame_identity`) of the frames integrated since the last finished
        view, each with whether it had masks (objects) when it was."""
        self.last_view_frames: dict[bytes, bool] = {}
        """The same for the frames integrated in the last finished view."""
        self._last_identity: tuple[RGBDFrame, bytes] | None = None
        """The last frame asked about and its identity: :meth:`holds` and then :meth:`integrate`
        ask about the same frame, and the digest reads its whole depth image."""

    @property
    def iteration(self) -> int:
        """Iteration of the last finished view, -1 before the first."""
        return -1 if self.latest is None else self.latest.iteration

    def holds(self, frame: RGBDFrame) -> bool:
        """Whether a copy of ``frame`` was integrated in the current view or the last finished one:
        what capture sends again is its last view, and frames of it that came the first time (some
        did, or all, before their answer or the rest were lost) are in the memory already. A copy
        that went in without masks (no segmentation worker answered) does not hold a copy that has
        them: that one still brings the frame's objects."""
        identity = self._identity(frame)
        held = self.view_frames.get(identity, self.last_view_frames.get(identity))
        return held is not None and (held or frame.instance_mask is None)

    def _identity(self, frame: RGBDFrame) -> bytes:
        if self._last_identity is None or self._last_identity[0] is not frame:
            self._last_identity = (frame, frame_identity(frame))
        return self._last_identity[1]

    def integrate(self, frame: RGBDFrame) -> dict[int, int]:
        """Fuse one frame; returns frame label -> object id. Raises FrameRejected, changing nothing.
        It does not look for copies: a caller that may get frames twice asks :meth:`holds` first."""
        started = time.perf_counter()
        check_frame(frame, self.config.intake)
        identity = self._identity(frame)
        registration = self.localiser.register(frame)
        localised = time.perf_counter()
        frame = replace(frame, T_world_cam=registration.T_map_cam)
        observation = observe(frame, self.config.intake)
        self.occupancy.check_cover(*self.occupancy.required_box(observation))
        self.localiser.commit(frame, registration)
        intake = time.perf_counter()
        labels_to_ids = self.tracker.integrate(observation.detections, self.structure())
        objects = time.perf_counter()
        self.occupancy.integrate(observation)
        grid = time.perf_counter()
        if self.dense is not None:
            self.dense.integrate(frame)
        self.stage_seconds.update(localise=localised - started, intake=intake - localised, objects=objects - intake,
                                  grid=grid - objects, dense=time.perf_counter() - grid)
        self.n_frames += 1
        self.view_frames[identity] = self.view_frames.get(identity, False) or frame.instance_mask is not None
        return labels_to_ids

    def finish_view(self, view: ViewDone) -> SceneState:
        """The per-view work after view ``view.iteration``; returns (and keeps) the new state.

        The robot's pose in the state is its odometry pose under the current correction (capture's
        map estimate came before this view's frames were registered)."""
        started = time.perf_counter()
        pose = view.pose if view.odom_pose is None else MapFrame(self.localiser.T_map_odom).pose_to_map(view.odom_pose)
        self.occupancy.mark_robot(np.array([pose.x, pose.y]))
        layout = estimate_layout(self.grid_layers(), self.config.layout)
        laid_out = time.perf_counter()
        self.tracker.finalize_view(layout)
        cleaned = time.perf_counter()
        self.latest = self.scene_state(view.iteration, layout, pose)
        self.last_view_frames, self.view_frames = self.view_frames, {}
        self.stage_seconds.update(layout=laid_out - started, clean=cleaned - laid_out,
                                  state=time.perf_counter() - cleaned)
        return self.latest

    def structure(self) -> Layout:
        """The floor and walls that detections' points are checked against: the floor height as
        estimated now, the walls of the last view's layout (none before it)."""
        walls = [] if self.latest is None else self.latest.layout.walls
        return Layout(floor_z=self.occupancy.floor_z, walls=walls)

    def grid_layers(self) -> GridLayers:
        """What the layout reads of the occupancy grid."""
        occupancy = self.occupancy
        structure, obstacle = occupancy.structure_mask(), occupancy.obstacle_mask()
        return GridLayers(known=occupancy.free_mask() | obstacle | structure, obstacle=obstacle,
                          structure=structure, structure_centroid=occupancy.structure_centroids(),
                          structure_top=occupancy.structure_top,
                          origin=occupancy.origin.copy(), resolution=occupancy.config.resolution_m,
                          floor_z=occupancy.floor_z)

    @property
    def bytes_held(self) -> int:
        """Bytes of the scene memory: object clouds, grid layers and the dense TSDF if any."""
        dense = self.dense.nbytes if self.dense is not None else 0
        return self.tracker.nbytes + self.occupancy.nbytes + self.localiser.nbytes + dense

    def scene_state(self, iteration: int, layout: Layout, pose: RobotPose) -> SceneState:
        """The SceneState message of the memory as it is now."""
        objects = [ObjectState(id=obj.id, category_scores=obj.probabilities(), points=obj.points.copy(),
                               version=obj.version, n_frames=obj.n_frames)
                   for obj in self.tracker.reported()]
        return SceneState(iteration=iteration, grid=self.occupancy.grid(), layout=layout, objects=objects,
                          robot_pose=RobotPose(x=pose.x, y=pose.y, yaw=pose.yaw), bytes_held=self.bytes_held)

    def correction(self, iteration: int) -> LocalisationCorrection:
        """The localisation correction after view ``iteration``, with its last frame's registration."""
        last = self.localiser.last or Registration(np.eye(4), np.eye(4), accepted=False, reason="no frame")
        return LocalisationCorrection(iteration=iteration, T_map_odom=self.localiser.T_map_odom.copy(),
                                      T_map_cam=last.T_map_cam, T_odom_cam=last.T_odom_cam, accepted=last.accepted,
                                      fitness=min(1.0, max(0.0, last.fitness)),
                                      rmse_m=last.rmse_m if np.isfinite(last.rmse_m) else 0.0,
                                      reason=last.reason)

    # ------------------------------------------------------------ checkpoints

    def to_state(self) -> dict[str, Any]:
        """Everything needed to continue exactly where this memory is (see :mod:`.checkpoint`)."""
        return {"n_frames": self.n_frames, "tracker": self.tracker.to_state(), "localiser": self.localiser.to_state(),
                "occupancy": self.occupancy.to_state(),
                "dense": self.dense.to_state() if self.dense is not None else None,
                "latest": encode(self.latest) if self.latest is not None else None,
                "view_frames": list(self.view_frames.items()), "last_view_frames": list(self.last_view_frames.items())}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`to_state` tree (ValueError if it does not fit this config)."""
        if (state["dense"] is not None) != (self.dense is not None):
            raise ValueError("checkpoint and config disagree on dense mode")
        self.n_frames = int(state["n_frames"])
        self.tracker.load_state(state["tracker"])
        self.localiser.load_state(state["localiser"])
        self.occupancy.load_state(state["occupancy"])
        if self.dense is not None:
            self.dense.load_state(state["dense"])
        self.latest = decode(state["latest"], SceneState) if state["latest"] is not None else None
        # a checkpoint written before frames were remembered has none: every copy counts as new
        self.view_frames = {bytes(identity): bool(masked) for identity, masked in state.get("view_frames", [])}
        self.last_view_frames = {bytes(identity): bool(masked) for identity, masked in state.get("last_view_frames", [])}
