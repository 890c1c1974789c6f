"""The fusion service: frames and views in, the checkpointed scene state out (docs/architecture.md).

Per robot. It integrates every ``sensor/rgbd`` RGBDFrame as it comes (a frame that would corrupt
the memory is rejected with its reason, counted in ``rejected_frames`` and logged; frames the codec
already refuses are the runtime's ``rejected``), after asking the ``segmentation`` expert for the
masks of a frame that carries none (:mod:`services.fusion.segmentation`; a frame the expert cannot
answer for — no worker came within ``segmentation.wait_for_workers_s``; a call whose workers dropped
out mid-call is made again once one is back, counted in ``segment_calls_made_again`` — is
integrated without objects and counted in ``unsegmented_frames``). Up to
``segmentation.in_flight`` frames are segmented at once while earlier ones are integrated, always in
the order they came, so the expert's latency overlaps fusion's own work. On ``sensor/view`` ViewDone k it runs the per-view
work, checkpoints its memory to ``<checkpoint_dir>/<robot>/<scan>/fusion.ckpt`` and then
publishes SceneState(iteration=k) on ``fusion/state`` (congestion control BLOCK, it is large), and
answers queries on ``fusion/state`` with the latest state; on stop it finishes a view still waiting for its
frames, or checkpoints the frames that came since the last view. On start it restores that
checkpoint when one of this robot and scan exists, so a fusion killed mid-scan comes back with the
state of its last view, and announces it (publishes it once, ``announce_delay_s`` after start): a
view that was in progress when it died is lost with its frames, and the planner, seeing the older
state, sends that view's goal again (capture sends the view's frames again). A ViewDone whose
first frames never came (they went out before this process subscribed) is refused once the same
way: fusion republishes its latest state instead of fusing a partial view. A ViewDone for a view already fused (a duplicate after a restart) republishes the latest
state instead of fusing again. A view's frames sent again bring copies of the frames of it that
came the first time (before the refusal, or before the answers that were lost): a copy of a frame
of the current or the last view is skipped (``duplicate_frames``), so no frame counts twice — an
object seen in one frame is not reported as seen in two — unless the frame went in without masks
and its copy has them (its objects count once then). Frames and views come on separate subscriptions, so a ViewDone
may overtake the last frames of its view: it waits until a frame with its ``last_seq`` came, or
``view_wait_s`` passed.

The algorithms live in :mod:`services.fusion.scene` and the modules it composes.
"""

from __future__ import annotations

import logging
import time

from common import keys
from common.config import service_config
from common.logs import event
from common.messages import RGBDFrame, ViewDone
from common.runtime import Service
from common.transport import alive_now
from services.fusion.checkpoint import checkpoint_path, load_checkpoint, save_checkpoint
from services.fusion.intake import FrameRejected
from services.fusion.scene import FusionConfig, SceneFusion
from services.fusion.segmentation import SegmentingQueue


class FusionService(Service):
    """The robot's memory: per-object partial clouds, occupancy grid and layout (paper §3, §4.1)."""

    name = "fusion"
    per_robot = True

    def configure(self) -> None:
        self.config = service_config(self.deployment, "fusion", FusionConfig)
        self.fusion = SceneFusion(self.config)
        self.checkpoint_file = checkpoint_path(self.config.checkpoint_dir, self.robot, self.scan)
        self.counters.update(frames=0, rejected_frames=0, views=0, segmented_frames=0, unsegmented_frames=0)
        self._frames_in_view = 0
        self._last_frame_seq = -1
        """Sequence number of the latest frame received since the last view (frames come in order; a
        restarted capture numbers its frames from 0 again, so this is the latest, not the highest)."""
        self._first_frame_seq: int | None = None
        """Lowest sequence number of the frames received since the last view (None: none came)."""
        self._refused_view = -1
        """The iteration of the last view refused as incomplete (each view is refused once at most)."""
        self._announce = False
        """A restored state is still to be announced (see :meth:`announce_restored`)."""
        self._told_lacking = False
        """The planner was told, since the last view fused, that a view is lacking (an announcement
        or a refusal): once is enough, the goal is sent again once."""
        self._announce_by: float | None = None
        """After a freeze, the time (time.monotonic()) by which the latest state is announced, if
        the planner cannot be heard sooner (see :meth:`check_frozen`); None: nothing to announce."""
        self._pending: tuple[ViewDone, float] | None = None
        """A view waiting for its last frames, with its deadline (time.monotonic())."""
        self._checkpoint_due = False
        """The last checkpoint could not be written (see :meth:`save`)."""
        if self.config.checkpoint:
            self.restore()
        self.state_publisher = self.publisher(keys.FUSION_STATE, large=True)
        self.correction_publisher = self.publisher(keys.LOCALISATION)
        segmentation = self.config.segmentation
        self.segmenter = (self.pool("segmentation", timeout_s=segmentation.timeout_s, attempts=segmentation.attempts)
                          if segmentation.enabled else None)
        self.frames = SegmentingQueue(self.segmenter, segmentation)
        """Frames received and not yet integrated, each with its segmentation request."""
        self.subscribe(keys.RGBD, RGBDFrame, self.on_frame, capacity=16)
        self.every(0.01, self.integrate_ready)
        self.subscribe(keys.VIEW, ViewDone, self.on_view, capacity=16)
        self.serve_latest(keys.FUSION_STATE, lambda: self.fusion.latest)
        self.every(0.1, self.check_pending)
        self.every(self.config.announce_delay_s, self.announce_restored)
        self.every(self.config.checkpoint_retry_s, self.retry_checkpoint)
        self._ticked = time.monotonic()
        self.every(min(1.0, self.config.frozen_after_s / 4), self.check_frozen)

    def restore(self) -> None:
        """Load this robot and scan's checkpoint, if there is a usable one: the file, else (corrupted)
        its mirror copy, with a warning."""
        state, unusable = load_checkpoint(self.checkpoint_file, self.robot, self.scan)
        if unusable:
            self.counters["checkpoint_fallbacks"] += 1
            event(self.log, logging.WARNING, "checkpoint unusable: " + ("restoring its mirror copy"
                  if state is not None else "starting empty"), path=str(self.checkpoint_file), errors=unusable)
        try:
            if state is not None:
                self.fusion.load_state(state)
        except (ValueError, KeyError, TypeError) as exc:
            event(self.log, logging.WARNING, "checkpoint unusable, starting empty", path=str(self.checkpoint_file),
                  error=str(exc))
            self.fusion = SceneFusion(self.config)
            return
        if state is not None:
            self._announce = self.fusion.latest is not None
            event(self.log, logging.INFO, "restored checkpoint", path=str(self.checkpoint_file),
                  iteration=self.fusion.iteration, frames=self.fusion.n_frames,
                  objects=len(self.fusion.tracker.objects))

    def announce_restored(self) -> None:
        """Publish the restored latest state once, ``announce_delay_s`` after start (when the
        planner's subscription has reached this new session): a planner waiting for a later view
        learns at once that it was lost with the process, and sends its goal again."""
        if self._announce:
            self._announce = False
            self.counters["restored_announced"] += 1
            self._tell_lacking()

    def _tell_lacking(self) -> None:
        """Publish the latest state as the sign that a later view is lacking, once per view fused."""
        if not self._told_lacking:
            self._told_lacking = True
            self.state_publisher.put(self.fusion.latest)

    def check_frozen(self) -> None:
        """After the loop stood still ``frozen_after_s`` (see FusionConfig), announce the latest
        state — a view whose ViewDone or frames were lost meanwhile is taken again — as soon as
        the planner can be heard, or after ``frozen_announce_wait_s``."""
        now, last = time.monotonic(), self._ticked
        self._ticked = now
        if now - last >= self.config.frozen_after_s and self.fusion.latest is not None:
            self.counters["freezes_announced"] += 1
            event(self.log, logging.WARNING, "the loop stood still (frozen or starved): announcing the latest state "
                  "once the planner can hear it", stood_s=round(now - last, 1), latest=self.fusion.iteration)
            self._announce_by = now + self.config.frozen_announce_wait_s
        if self._announce_by is not None and (now >= self._announce_by or self.planner_heard()):
            self._announce_by = None
            self.state_publisher.put(self.fusion.latest)

    def planner_heard(self) -> bool:
        """Whether this robot's planner's liveliness token answers a query (through the router)."""
        return bool(alive_now(self.bus.session, keys.robot_alive(self.robot, "planner"), timeout_s=0.5))

    def on_frame(self, frame: RGBDFrame) -> None:
        """Queue a frame (sent to the expert when it has no masks) and integrate those whose turn has come."""
        self.frames.put(frame)
        self.integrate_ready()

    def integrate_ready(self, wait: bool = False) -> None:
        """Integrate the queued frames whose masks are in (all of them, waiting, when ``wait``)."""
        for frame, failure, sent in self.frames.take(wait):
            if failure is not None:
                self.counters["unsegmented_frames"] += 1
                event(self.log, logging.WARNING, "frame not segmented, integrating it without objects",
                      seq=frame.header.seq, error=str(failure))
            elif sent:
                self.counters["segmented_frames"] += 1
            self.integrate(frame)
        if self.frames.calls_made_again:
            self.counters["segment_calls_made_again"] = self.frames.calls_made_again

    def integrate(self, frame: RGBDFrame) -> None:
        """Integrate one frame — unless a copy of it is in the memory already (see
        :meth:`SceneFusion.holds`) — then finish a view that was waiting for it."""
        if frame.header.seq < self._last_frame_seq:  # capture restarted: its sequence numbers begin again
            event(self.log, logging.INFO, "frame sequence went back (a restarted capture)", seq=frame.header.seq,
                  latest=self._last_frame_seq)
        self._last_frame_seq = frame.header.seq  # frames come in order: the latest is the view's furthest
        if self._first_frame_seq is None or frame.header.seq < self._first_frame_seq:
            self._first_frame_seq = frame.header.seq
        if self.fusion.holds(frame):  # a copy sent again of a frame that came the first time
            self.counters["duplicate_frames"] += 1
            event(self.log, logging.INFO, "frame integrated already (sent again): skipped", seq=frame.header.seq)
        else:
            try:
                self.fusion.integrate(frame)
            except FrameRejected as exc:
                self.counters["rejected_frames"] += 1
                event(self.log, logging.WARNING, "rejected frame", seq=frame.header.seq, reason=str(exc))
            else:
                self.counters["frames"] += 1
                self._frames_in_view += 1
        if self._pending is not None and self._last_frame_seq >= self._pending[0].last_seq:
            self.finish_or_refuse(self._pending[0])
        elif self._pending is not None:  # frames are still coming: the wait runs from the latest
            self._pending = (self._pending[0], time.monotonic() + self.config.view_wait_s)

    def on_view(self, view: ViewDone) -> None:
        if view.iteration <= self.fusion.iteration:
            event(self.log, logging.INFO, "view already fused, republishing the latest state",
                  iteration=view.iteration, latest=self.fusion.iteration)
            self.state_publisher.put(self.fusion.latest)
            return
        if self._last_frame_seq < view.last_seq:
            # Frames and views arrive on different subscriptions: the view may overtake its last frames.
            self._pending = (view, time.monotonic() + self.config.view_wait_s)
            return
        self.finish_or_refuse(view)

    def finish_or_refuse(self, view: ViewDone, *, waited: bool = False) -> None:
        """Fuse ``view`` — unless its first frames never came (see :meth:`missed_start`)."""
        self._pending = None
        if not self.missed_start(view, waited=waited):
            self.finish_view(view)

    def missed_start(self, view: ViewDone, *, waited: bool) -> bool:
        """Refuse, once, a view whose first frames never came — a frame of it came, but not its
        first (frames come in order), or none came within ``view_wait_s`` (``waited``): this process
        started after them, a fusion restarted mid-view. It republishes its latest state instead
        (unless its announced restored state said so already), which tells the planner the view is
        lacking, and capture sends the view's frames again. Refused once, a view whose frames stay
        missing is fused with what came."""
        if view.iteration == self._refused_view or self.fusion.latest is None:
            return False
        first = self._first_frame_seq
        if (first is None and not waited) or (first is not None and first <= view.first_seq):
            return False
        self._refused_view = view.iteration
        self.counters["views_refused_incomplete"] += 1
        event(self.log, logging.WARNING, "view's first frames never came: republishing the latest state instead",
              iteration=view.iteration, first_seq=view.first_seq, first_frame_seq=self._first_frame_seq,
              latest=self.fusion.iteration)
        self._tell_lacking()
        return True

    def check_pending(self) -> None:
        """Finish a view whose last frames did not come within ``view_wait_s``."""
        if self._pending is not None and time.monotonic() >= self._pending[1]:
            self.integrate_ready(wait=True)  # frames still being segmented are not missing
        if self._pending is not None and time.monotonic() >= self._pending[1]:
            event(self.log, logging.WARNING, "view's last frames missing after view_wait_s",
                  iteration=self._pending[0].iteration, last_seq=self._pending[0].last_seq,
                  last_frame_seq=self._last_frame_seq)
            self.finish_or_refuse(self._pending[0], waited=True)

    def finish_view(self, view: ViewDone) -> None:
        """The per-view work, publication and checkpoint of view ``view.iteration``."""
        self._pending = None
        started = time.perf_counter()
        state = self.fusion.finish_view(view)
        finished = time.perf_counter()
        # Checkpoint first: killed in between, the restarted fusion holds this view and answers the
        # ViewDone sent again with it; published first, the view could be seen and then lost.
        size = self.save() if self.config.checkpoint else 0
        correction = self.fusion.correction(view.iteration)
        self.correction_publisher.put(correction)  # before the state: the next goal is planned on it
        self.state_publisher.put(state)
        self.counters["views"] += 1
        event(self.log, logging.INFO, "view fused", iteration=view.iteration, frames=self._frames_in_view,
              expected_frames=view.last_seq - view.first_seq + 1, objects=len(state.objects),
              bytes_held=state.bytes_held, walls=len(state.layout.walls),
              view_ms=round((finished - started) * 1e3, 1), checkpoint_kb=round(size / 1024),
              localised=correction.accepted, fitness=round(correction.fitness, 3),
              rmse_cm=round(correction.rmse_m * 100, 2), **({"rejected": correction.reason} if correction.reason else {}))
        self._frames_in_view = 0
        self._last_frame_seq = -1
        self._first_frame_seq = None
        self._told_lacking = False

    def on_stop(self) -> None:
        """Finish a view still waiting for its last frames (publish and checkpoint it), or
        checkpoint the frames integrated since the last view, so a restart loses nothing."""
        if not hasattr(self, "state_publisher"):  # configure failed before it could fuse
            return
        self.integrate_ready(wait=True)
        self.frames.close()
        if self._pending is not None:
            self.finish_view(self._pending[0])
        elif self.config.checkpoint and (self._frames_in_view or self._checkpoint_due) and self.save():
            event(self.log, logging.INFO, "checkpointed on stop", frames_since_view=self._frames_in_view)

    def save(self) -> int:
        """Checkpoint the memory; its size in bytes, 0 when it cannot be written (a full disk: the
        scan goes on from memory, loudly, and :meth:`retry_checkpoint` writes it once it can)."""
        try:
            size = save_checkpoint(self.checkpoint_file, self.robot, self.scan, self.fusion.to_state())
        except OSError as exc:
            if not self._checkpoint_due:  # once per outage: the retries fail quietly until one succeeds
                self.counters["checkpoint_failures"] += 1
                event(self.log, logging.ERROR, "checkpoint not written: a restart now would lose the views "
                      "since the last one written", path=str(self.checkpoint_file), error=str(exc))
            self._checkpoint_due = True
            return 0
        if self._checkpoint_due:
            self._checkpoint_due = False
            self.counters["writes_recovered"] += 1
            event(self.log, logging.WARNING, "checkpoint written again", path=str(self.checkpoint_file),
                  iteration=self.fusion.iteration)
        return size

    def retry_checkpoint(self) -> None:
        """Write the checkpoint a failed save left due (see :meth:`save`)."""
        if self._checkpoint_due:
            self.save()
