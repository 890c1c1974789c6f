"""The capture service: executes NavGoals and publishes what the camera sees (docs/architecture.md).

For each NavGoal k (see the scan-loop protocol): follow the path (NavStatus "moving"), capture
``frames_per_view`` RGBDFrames at the goal (and one every ``frames_while_moving_m`` on the way), publish NavStatus "reached" — or "failed" with the reason, after stopping short of
the collision and still capturing where it stopped — then ViewDone k with cumulative odometry.
An empty path means "capture where you stand" (goal 0). An older goal is ignored; the last goal
again sends its view's frames again (its answer or its view was lost: a fusion restarted mid-view). Pose, odometry and the last iteration are checkpointed after every view,
so a restarted capture resumes where the robot is instead of teleporting it home.

The base moves only through the safety gate (services.capture.safety): an operator's start,
pause, resume and stop, an e-stop topic and the planner's heartbeat hold it, from their own threads,
while this loop drives.

Goals come in the planner's map frame and the base drives by its odometry: capture converts them
with fusion's latest localisation correction (services.capture.map_frame, checkpointed too), and
reports every pose in both frames (``T_world_cam`` / ``pose``: map estimate; ``T_odom_cam`` /
``odom_pose``: odometry).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from common import keys
from common.atomic import read_mirrored, write_mirrored
from common.config import service_config
from common.logs import event
from common.map_frame import MapFrame
from common.messages import (
    Heartbeat,
    LocalisationCorrection,
    NavGoal,
    NavStatus,
    Odometry,
    OperatorCommand,
    RGBDFrame,
    RobotPose,
    ViewDone,
)
from common.paths import state_dir
from common.runtime import Service
from services.capture.backends import CaptureBackend, CapturedFrame, Move, SimBackendConfig, build_backend
from services.capture.file_camera import FileCameraConfig
from services.capture.realsense_config import RealSenseConfig
from services.capture.ros2.base import Ros2BaseConfig
from services.capture.ros2.camera import Ros2CameraConfig
from services.capture.ros2.nav2 import Nav2BaseConfig
from services.capture.ros2.results import RosResults, RosResultsConfig
from services.capture.safety import Safety, SafetyConfig


@dataclass
class CaptureConfig:
    """The capture service."""

    camera: str = "sim"
    """The camera: sim, realsense (a D435i, live or a recording played as if live), file (a
    recording's views, with their poses: recompose scan-file) or ros2 (realsense2_camera's topics)."""
    base: str = "sim"
    """What carries it: sim, none (hand-held: the camera's own pose is the base's), ros2 (cmd_vel)
    or nav2 (Nav2 goals)."""
    mount: str = ""
    """Calibration file of the camera's mount on the base (T_base_cam; services.capture.rig.CameraMount);
    needed when the frames carry no pose of their own."""
    frames_per_view: int = 1
    """Frames captured at each goal."""
    frames_while_moving_m: float = 0.4
    """Also capture a frame every this many metres on the way (0 = only at the goal): fusion's
    localisation tracks odometry's drift through them (docs/localisation.md)."""
    frames_while_turning_deg: float = 45.0
    """Where a leg starts or the view ends with a turn in place larger than this, turn in steps
    of at most this many degrees and capture a frame after each (0 = turn in one go): a frame
    half a turn from the last sees little of what that one saw, and odometry's heading error
    over the turn would enter the map with it (docs/localisation.md)."""
    checkpoint_dir: str | None = None
    """Where pose/odometry are checkpointed (None: $RECOMPOSE_CACHE/state or ~/.cache/recompose/state)."""
    sim: SimBackendConfig = field(default_factory=SimBackendConfig)
    """The simulated robot (camera and base sim)."""
    realsense: RealSenseConfig = field(default_factory=RealSenseConfig)
    """The RealSense camera (camera realsense)."""
    file: FileCameraConfig = field(default_factory=FileCameraConfig)
    """The recording played as the camera (camera file)."""
    ros2_camera: Ros2CameraConfig = field(default_factory=Ros2CameraConfig)
    """realsense2_camera's topics through zenoh-bridge-ros2dds (camera ros2; docs/ros2.md)."""
    ros2_base: Ros2BaseConfig = field(default_factory=Ros2BaseConfig)
    """A ROS 2 base through zenoh-bridge-ros2dds: cmd_vel out, odom in (base ros2; docs/ros2.md)."""
    nav2: Nav2BaseConfig = field(default_factory=Nav2BaseConfig)
    """A ROS 2 base driven by its own Nav2 (NavigateToPose goals through the bridge; base nav2)."""
    ros2_results: RosResultsConfig = field(default_factory=RosResultsConfig)
    """The recomposition as RViz markers and map -> odom on tf, published into ROS 2 when the
    camera or base is a ROS 2 one (docs/ros2.md, "Seeing the scan in RViz")."""
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    """When the base may move: an operator's start, pause and stop, an e-stop topic, the planner's
    heartbeat (services.capture.safety, docs/operator.md)."""


def resample_path(waypoints: np.ndarray, start: np.ndarray, step_m: float, travelled_m: float = 0.0) -> list[np.ndarray]:
    """Split a path from ``start`` into consecutive chunks of about ``step_m`` metres each; the
    chunks end where the whole path's would when ``travelled_m`` of it lies behind ``start``
    already (a goal resumed on the way: its frames are taken where they would have been)."""
    points = np.vstack([start[None], waypoints])
    legs = np.diff(points, axis=0)
    lengths = np.hypot(legs[:, 0], legs[:, 1])
    total = float(lengths.sum())
    if total < 1e-6 or step_m <= 0:
        return [waypoints]
    cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
    lead = float(lengths[0]) if travelled_m > 0 else 0.0  # resumed: from where it steps onto the path
    marks = lead + np.arange(step_m - travelled_m % step_m, total - lead, step_m)
    marks = marks[marks > 1e-6]
    stops = np.column_stack([np.interp(marks, cumulative, points[:, 0]), np.interp(marks, cumulative, points[:, 1])])
    chunks, previous = [], 0.0
    for mark, stop in zip([*marks, total], [*stops, points[-1]], strict=True):
        inner = points[1:-1][(cumulative[1:-1] > previous) & (cumulative[1:-1] < mark)]
        chunks.append(np.vstack([inner, stop[None]]))
        previous = mark
    return chunks


def turn_steps(from_yaw: float, to_yaw: float, step_deg: float) -> list[float]:
    """The headings (rad) to stop at on the shorter way round from ``from_yaw`` to ``to_yaw``, at
    most ``step_deg`` apart, ``to_yaw`` excluded (none for a turn within one step, or step 0)."""
    turn = (to_yaw - from_yaw + np.pi) % (2 * np.pi) - np.pi
    if step_deg <= 0 or abs(turn) <= np.radians(step_deg):
        return []
    count = int(np.ceil(abs(turn) / np.radians(step_deg)))
    return [float(from_yaw + turn * k / count) for k in range(1, count)]


def remaining_path(waypoints: np.ndarray, position: np.ndarray,
                   tolerance_m: float = 0.25) -> tuple[np.ndarray, float]:
    """What is left of a path for a robot standing on it, and how far along it the robot is: when
    ``position`` (2,) lies within ``tolerance_m`` of a segment between ``waypoints`` (N, 2) and
    past the first waypoint, the path from that point on (a capture restarted on the way to a goal
    goes on from where it stopped instead of driving back along what it already drove); else
    ``waypoints`` unchanged and 0. The nearest segment counts, the earliest of equals. Metres,
    odometry frame."""
    if len(waypoints) < 2:
        return waypoints, 0.0
    starts, legs = waypoints[:-1], np.diff(waypoints, axis=0)
    along = np.clip(((position - starts) * legs).sum(axis=1) / np.maximum((legs**2).sum(axis=1), 1e-12), 0.0, 1.0)
    nearest = starts + along[:, None] * legs
    distance = np.linalg.norm(nearest - position, axis=1)
    segment = int(np.argmin(distance))
    if distance[segment] > tolerance_m or (segment == 0 and along[0] == 0.0):
        return waypoints, 0.0
    lengths = np.hypot(legs[:, 0], legs[:, 1])
    travelled_m = float(lengths[:segment].sum() + along[segment] * lengths[segment])
    return np.vstack([nearest[segment][None], waypoints[segment + 1:]]), travelled_m


class CaptureService(Service):
    """The robot's body on the bus."""

    name = "capture"

    def configure(self) -> None:
        self.config = service_config(self.deployment, "capture", CaptureConfig)
        if self.config.frames_per_view < 1:
            raise ValueError("capture.frames_per_view must be >= 1")
        self.backend: CaptureBackend = build_backend(self.config.camera, self.config.base, self.config,
                                                     session=self.bus.session)
        self.checkpoint = state_dir(self.config.checkpoint_dir) / self.robot / self.scan / "capture.json"
        self.last_iteration = -1
        self.last_view: tuple[list[CapturedFrame], bool, str] | None = None
        """The last view's frames as captured, whether its goal was reached, and why not: what a
        repeat of its goal sends again (None after a restart: the view is captured again in place)."""
        self.odometry_base = Odometry()
        self.map = MapFrame()
        """The latest localisation correction: where the odometry frame sits in the planner's map."""
        self._restore()
        self.frames = self.publisher(keys.RGBD, large=True)
        self.status = self.publisher(keys.NAV_STATUS)
        self.views = self.publisher(keys.VIEW)
        self.subscribe(keys.LOCALISATION, LocalisationCorrection, self.on_correction, capacity=4)
        self.subscribe(keys.NAV_GOAL, NavGoal, self.on_goal, capacity=4)
        self.operator_state = self.publisher(keys.OPERATOR_STATE)
        self.safety = Safety(self.config.safety, self.config.base, self.bus.session, self.backend.stop,
                             self.operator_state.put)
        self.subscribe_now(keys.OPERATOR_COMMAND, OperatorCommand, self.safety.on_command, any_scan=True)
        self.subscribe_now(keys.PLANNER_HEARTBEAT, Heartbeat, self.safety.on_heartbeat)
        ros = {self.config.camera, self.config.base} & {"ros2", "nav2"}
        self.ros_results = (RosResults(self.bus.session, self.robot, self.scan, self.config.ros2_results,
                                       T_map_odom=self.map.T_map_odom)
                            if ros and self.config.ros2_results.enabled else None)

    def _restore(self) -> None:
        """Resume from the checkpoint. One that cannot be read (truncated, edited, of another
        layout) is set aside as ``capture.json.bad`` with a warning, and capture resumes from its
        mirror copy, or starts clean when that is unusable too."""
        restored, unusable = read_mirrored(self.checkpoint, self._parse_checkpoint)
        if unusable:
            self.counters["checkpoint_fallbacks"] += 1
            aside = self.checkpoint.with_name(self.checkpoint.name + ".bad")
            if self.checkpoint.exists() and unusable[0].startswith(self.checkpoint.name + ":"):
                self.checkpoint.replace(aside)
            event(self.log, logging.WARNING, "unreadable checkpoint set aside; " + (
                  "resuming from its mirror copy" if restored else "starting clean"), path=str(aside),
                  errors=unusable)
        if restored is None:
            return
        iteration, odometry, pose, pitch, correction = restored
        self.last_iteration, self.odometry_base, self.map = iteration, odometry, correction
        self.backend.restore(pose, pitch, views=iteration + 1)
        event(self.log, logging.INFO, "restored", iteration=self.last_iteration, **asdict(pose))

    @staticmethod
    def _parse_checkpoint(payload: bytes) -> tuple[int, Odometry, RobotPose, float, MapFrame]:
        """A checkpoint's iteration, odometry, pose, camera pitch and map correction."""
        saved = json.loads(payload)
        correction = MapFrame(np.array(saved.get("T_map_odom", np.eye(4)), dtype=np.float64).reshape(4, 4))
        return (int(saved["iteration"]), Odometry(**saved["odometry"]), RobotPose(**saved["pose"]),
                float(saved["camera_pitch"]), correction)

    def _save(self) -> None:
        """Checkpoint pose, odometry and the last iteration; one that cannot be written (a full
        disk) is logged and counted, and the next view's checkpoint tries again."""
        try:
            write_mirrored(self.checkpoint, json.dumps({
                "iteration": self.last_iteration, "pose": asdict(self.backend.pose),
                "odometry": asdict(self.odometry()), "camera_pitch": self.backend.camera_pitch,
                "T_map_odom": self.map.T_map_odom.tolist()}).encode())
        except OSError as exc:
            self.counters["checkpoint_failures"] += 1
            event(self.log, logging.ERROR, "checkpoint not written", path=str(self.checkpoint), error=str(exc))

    def odometry(self) -> Odometry:
        """Cumulative odometry of the scan (across restarts)."""
        now = self.backend.odometry
        return Odometry(distance_m=self.odometry_base.distance_m + now.distance_m,
                        motion_s=self.odometry_base.motion_s + now.motion_s)

    def on_correction(self, correction: LocalisationCorrection) -> None:
        """Take fusion's latest map-to-odometry correction for the goals and poses to come."""
        self.map = MapFrame(correction.T_map_odom)

    def _publish_frame(self, frame: CapturedFrame) -> int:
        height, width = frame.depth.shape
        return self.frames.put(RGBDFrame(K=frame.K, width=width, height=height,
                                         T_world_cam=self.map.camera_to_map(frame.T_odom_cam), T_odom_cam=frame.T_odom_cam,
                                         color=frame.color, depth=frame.depth, depth_scale=frame.depth_scale,
                                         instance_mask=frame.instance_mask, labels=frame.labels))

    def _status(self, goal: NavGoal, state: str, detail: str = "") -> None:
        odom_pose = self.backend.pose
        self.status.put(NavStatus(iteration=goal.iteration, state=state, pose=self.map.pose_to_map(odom_pose),
                                  odom_pose=odom_pose, odometry=self.odometry(), detail=detail,
                                  last_view=state != "moving" and self.backend.exhausted))

    def on_goal(self, goal: NavGoal) -> None:
        """Execute one goal: move, capture, report, ViewDone.

        An older goal is ignored. The last goal again means its answer or its view was lost (the
        planner resends a goal no NavStatus answered, or whose view fusion does not have: a fusion
        restarted mid-view), so the view's frames are sent again as they were captured, then its
        NavStatus and ViewDone (fusion republishes its state for a view it already fused). Sending
        the same frames, not new ones, keeps the scan what it would have been without the loss;
        a capture restarted since has no frames of it and captures the view again where the robot
        stands, without moving.
        """
        if goal.iteration < self.last_iteration:
            event(self.log, logging.INFO, "ignored an old goal", iteration=goal.iteration)
            return
        if goal.iteration == self.last_iteration and self.last_view is not None:
            frames, reached, detail = self.last_view
            event(self.log, logging.WARNING, "goal repeated: sending its view's frames again",
                  iteration=goal.iteration, frames=len(frames))
            self.counters["views_resent"] += 1
            self._report_view(goal, [self._publish_frame(frame) for frame in frames], reached, detail)
            return
        if goal.iteration == self.last_iteration:
            event(self.log, logging.WARNING, "goal repeated: capturing its view again in place", iteration=goal.iteration)
            goal = replace(goal, path=np.zeros((0, 2)))
        captured: list[CapturedFrame] = []

        def take() -> int:
            captured.append(self.backend.capture())
            return self._publish_frame(captured[-1])

        seqs: list[int] = []
        reached, detail = True, ""
        if len(goal.path):
            self._status(goal, "moving")
            start = np.array([self.backend.pose.x, self.backend.pose.y])
            path, yaw = self.map.path_to_odom(goal.path), self.map.yaw_to_odom(goal.target.yaw)
            path, travelled_m = remaining_path(path, start)
            chunks = resample_path(path, start, self.config.frames_while_moving_m, travelled_m)
            for index, chunk in enumerate(chunks):
                last = index == len(chunks) - 1
                move = self._turn_with_frames(goal, self._heading_to(chunk[0]), take, seqs)
                if move.reached:
                    move = self._drive(goal, chunk, yaw if last and not self.config.frames_while_turning_deg else None)
                if move.reached and last and self.config.frames_while_turning_deg:
                    move = self._turn_with_frames(goal, yaw, take, seqs)
                    if move.reached:
                        move = self._drive(goal, self._standing(), yaw)
                if not move.reached:
                    reached, detail = False, move.detail
                    break
                if not last:
                    seqs.append(take())
                    self._status(goal, "moving")  # still under way: the planner's wait for an answer starts again
        for _ in range(self.config.frames_per_view):
            if seqs and self.backend.exhausted:
                break  # a recording's end: the view has what was left
            seqs.append(take())
        self.last_view = (captured, reached, detail)
        self._report_view(goal, seqs, reached, detail)

    def _report_view(self, goal: NavGoal, seqs: list[int], reached: bool, detail: str) -> None:
        """NavStatus and ViewDone of ``goal``'s view (its frames ``seqs`` are out), then the checkpoint."""
        self._status(goal, "reached" if reached else "failed", detail)
        if not reached:
            event(self.log, logging.WARNING, "goal not reached", iteration=goal.iteration, detail=detail)
        self.last_iteration = goal.iteration
        odom_pose, T_odom_cam = self.backend.pose, self.backend.camera_pose
        self.views.put(ViewDone(iteration=goal.iteration, pose=self.map.pose_to_map(odom_pose),
                                T_world_cam=self.map.camera_to_map(T_odom_cam), odom_pose=odom_pose,
                                T_odom_cam=T_odom_cam, first_seq=min(seqs), last_seq=max(seqs),
                                odometry=self.odometry()))
        self._save()

    def stop(self) -> None:
        """Stop the loop, and the base now: a leg under way would otherwise run to its end before
        the loop looks (signal-safe: the hold halts the base from the calling thread)."""
        super().stop()
        if hasattr(self, "safety"):
            self.safety.gate.hold("shutting down")

    def _standing(self) -> np.ndarray:
        """Where the base stands (odometry frame), as the one waypoint of a turn in place (a Nav2
        goal needs a position)."""
        return np.array([[self.backend.pose.x, self.backend.pose.y]])

    def _heading_to(self, point: np.ndarray) -> float | None:
        """The heading from the base to ``point`` (odometry frame); None when it stands there."""
        here = self.backend.pose
        if np.hypot(point[0] - here.x, point[1] - here.y) < 0.05:
            return None
        return float(np.arctan2(point[1] - here.y, point[0] - here.x))

    def _turn_with_frames(self, goal: NavGoal, heading: float | None, take: Callable[[], int],
                          seqs: list[int]) -> Move:
        """Turn in place toward ``heading`` in steps of ``frames_while_turning_deg``, capturing a
        frame (its seq into ``seqs``) after each step short of it; the last step is the caller's
        (the leg or the view that follows faces ``heading`` itself). None: no turn."""
        move = Move(reached=True, pose=self.backend.pose)
        if heading is None:
            return move
        for step in turn_steps(self.backend.pose.yaw, heading, self.config.frames_while_turning_deg):
            move = self._drive(goal, self._standing(), step)
            if not move.reached:
                return move
            seqs.append(take())
            self._status(goal, "moving")
        return move

    def _drive(self, goal: NavGoal, chunk: np.ndarray, yaw: float | None) -> Move:
        """One leg of ``goal``'s path, through the safety gate: wait while motion is held (saying
        so in a "moving" NavStatus); a leg a hold cut short is driven again once it is released;
        an operator's stop (or capture stopping) ends the goal where the base stands."""
        while True:
            if self.safety.gate.holds:
                self._status(goal, "moving", f"held: {', '.join(self.safety.gate.holds)}")
            if not self.safety.gate.wait_open(lambda: self.stopping):
                why = "stopped by the operator" if "stopped" in self.safety.gate.holds else "capture shutting down"
                return Move(reached=False, pose=self.backend.pose, detail=why)
            closures = self.safety.gate.closures
            self.safety.gate.driving(True)
            try:
                move = self.backend.move(chunk, yaw, goal.camera_pitch)
            finally:
                self.safety.gate.driving(False)
            if move.reached or self.safety.gate.closures == closures:
                return move
            event(self.log, logging.WARNING, "leg cut short by a hold; driving it again once released",
                  iteration=goal.iteration, holds=self.safety.gate.holds, detail=move.detail)

    def on_stop(self) -> None:
        """Halt the base, checkpoint where it stopped (once a goal ran), release the body."""
        if not hasattr(self, "backend"):  # configure failed before the body existed
            return
        try:
            if getattr(self, "ros_results", None) is not None:
                self.ros_results.close()
            if hasattr(self, "safety"):
                self.safety.close()
            self.backend.stop()
            if self.last_iteration >= 0:
                self._save()
        finally:
            self.backend.close()

