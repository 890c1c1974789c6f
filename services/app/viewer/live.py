"""The live viewer's subscriber: one robot's scan topics over Zenoh, into a rerun recording.

:class:`ScanViewer` subscribes to a robot's frames, scene states, recompositions, interest maps,
goals, statuses, views and scan end, decodes each (a bad message is counted, logged and skipped)
and hands it to :class:`~services.app.viewer.entities.SceneLogger`. It only listens: every
subscription keeps the latest samples (a ring), so a slow viewer drops what it cannot draw
instead of holding back the scan, and frames beyond ``max_frame_hz`` are skipped before they are
decoded. A viewer shows one scan, the one asked for or the first it sees; other scans' traffic
is counted and skipped.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import rerun as rr
import zenoh

from common import keys
from common.codec import Message, MessageError, decode
from common.config import TransportConfig
from common.messages import (
    Interest,
    NavGoal,
    NavStatus,
    Recomposition,
    RGBDFrame,
    ScanDone,
    SceneState,
    ViewDone,
)
from common.transport import Bus, Delivery, open_session
from services.app.viewer.entities import LogConfig, SceneLogger
from services.app.viewer.sinks import close_recording

log = logging.getLogger(__name__)

ROUTES: dict[str, type[Message]] = {
    keys.RGBD: RGBDFrame, keys.FUSION_STATE: SceneState, keys.RECOMPOSITION: Recomposition, keys.INTEREST: Interest,
    keys.NAV_GOAL: NavGoal, keys.NAV_STATUS: NavStatus, keys.VIEW: ViewDone, keys.SCAN_DONE: ScanDone}
"""Topic -> the message it carries, for every topic the viewer draws."""
KEEP_LATEST = {keys.RGBD: 1, keys.FUSION_STATE: 2, keys.RECOMPOSITION: 2, keys.INTEREST: 2}
"""How many samples of each large topic wait for the viewer (the rest keep 32): older ones are dropped."""


@dataclass
class ViewerConfig:
    """One live viewer."""

    max_frame_hz: float = 2.0
    """Most RGB-D frames logged per second of wall time; the others are skipped undecoded."""
    scan: str | None = None
    """The scan to show; None: the first one whose message arrives."""
    log: LogConfig = field(default_factory=LogConfig)
    """What each message costs to log."""


@dataclass
class ViewerStats:
    """What the viewer did with its deliveries, per topic."""

    received: Counter = field(default_factory=Counter)
    logged: Counter = field(default_factory=Counter)
    frames_skipped: int = 0
    """Frames not decoded because they came sooner than ``1 / max_frame_hz`` after the last logged one."""
    rejected: Counter = field(default_factory=Counter)
    """Payloads that are not valid messages (decoding failed)."""
    failed: Counter = field(default_factory=Counter)
    """Valid messages whose logging raised."""
    other_scan: Counter = field(default_factory=Counter)
    """Messages of scans other than the one shown."""
    cpu_s: Counter = field(default_factory=Counter)
    """Thread CPU seconds spent decoding and logging (rerun's own encoding threads not included)."""

    def line(self) -> str:
        """One summary line."""
        per_topic = ", ".join(f"{topic} {self.logged[topic]} ({1e3 * self.cpu_s[topic] / self.logged[topic]:.1f} ms each)"
                              for topic in sorted(self.logged))
        return (f"logged {sum(self.logged.values())}: {per_topic or 'nothing'}; frames skipped {self.frames_skipped}; "
                f"rejected {sum(self.rejected.values())}; failed {sum(self.failed.values())}; "
                f"other scans {sum(self.other_scan.values())}")


class ScanViewer:
    """Draws one robot's scan from its topics on ``session`` into ``recording``."""

    def __init__(self, session: zenoh.Session, robot: str, recording: rr.RecordingStream,
                 config: ViewerConfig | None = None):
        self.config = config or ViewerConfig()
        if self.config.max_frame_hz <= 0:
            raise ValueError(f"max_frame_hz: expected > 0, got {self.config.max_frame_hz}")
        self.logger = SceneLogger(recording, self.config.log)
        self.scan = self.config.scan
        """The scan shown (None until the first message, unless configured)."""
        self.done: ScanDone | None = None
        """The shown scan's ScanDone, once it came."""
        self.stats = ViewerStats()
        self._last_frame = float("-inf")
        self._bus = Bus(session, robot, scan="viewer")
        for topic in ROUTES:
            self._bus.subscribe(keys.topic(robot, topic), topic, capacity=KEEP_LATEST.get(topic, 32), keep_latest=True)

    def step(self, timeout_s: float = 0.2) -> bool:
        """Handle one delivery if one arrives within ``timeout_s``; whether one did."""
        delivery = self._bus.inbox.get(timeout=timeout_s)
        if delivery is None:
            return False
        self.handle(delivery)
        return True

    def handle(self, delivery: Delivery) -> None:
        """Decode one delivery and log it; never raises for what came over the wire."""
        topic = delivery.route
        self.stats.received[topic] += 1
        if topic == keys.RGBD and delivery.received - self._last_frame < 1.0 / self.config.max_frame_hz:
            self.stats.frames_skipped += 1
            return
        started = time.thread_time()
        try:
            msg = decode(delivery.payload, ROUTES[topic])
        except MessageError as error:
            self.stats.rejected[topic] += 1
            log.warning("viewer: rejected a %s message on %s (%d so far): %s", ROUTES[topic].__name__, delivery.key,
                        sum(self.stats.rejected.values()), error)
            return
        if self.scan is None:
            self.scan = msg.header.scan
            log.info("viewer: showing scan %s", self.scan)
        if msg.header.scan != self.scan:
            if not self.stats.other_scan[msg.header.scan]:
                log.warning("viewer: skipping scan %s (showing %s; start another viewer for it)", msg.header.scan,
                            self.scan)
            self.stats.other_scan[msg.header.scan] += 1
            return
        try:
            self.logger.log(msg)
        except Exception:  # a valid message the logger cannot draw must not end the viewer
            self.stats.failed[topic] += 1
            log.exception("viewer: could not log a %s", type(msg).__name__)
            return
        if topic == keys.RGBD:
            self._last_frame = delivery.received
        if isinstance(msg, ScanDone):
            self.done = msg
        self.stats.logged[topic] += 1
        self.stats.cpu_s[topic] += time.thread_time() - started

    def run(self, stop: threading.Event | None = None, *, until_done: bool = False, quiet_s: float = 1.0) -> None:
        """Handle deliveries until ``stop`` is set, or (``until_done``) until the scan is done and
        nothing more has come for ``quiet_s`` (the last recomposition may trail ScanDone)."""
        stop = stop or threading.Event()
        while not stop.is_set():
            if not self.step(0.2) and until_done and self.done is not None:
                self.drain(quiet_s)
                return

    def drain(self, quiet_s: float = 1.0) -> None:
        """Handle what is still in flight, until nothing has come for ``quiet_s``."""
        while self.step(quiet_s):
            pass

    def close(self) -> None:
        """Undeclare the subscriptions and close the session (the recording stays the caller's)."""
        self._bus.close()


class BackgroundViewer:
    """A :class:`ScanViewer` on a thread of its own that waits for its router: how the demo shows
    the scan it runs (its router is not up yet when the viewer starts)."""

    def __init__(self, transport: TransportConfig, robot: str, recording: rr.RecordingStream,
                 config: ViewerConfig | None = None, connect_timeout_s: float = 600.0):
        self.recording = recording
        self.viewer: ScanViewer | None = None
        """The viewer, once its session is open."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(transport, robot, config, connect_timeout_s),
                                        name="viewer", daemon=True)
        self._thread.start()

    def _run(self, transport: TransportConfig, robot: str, config: ViewerConfig | None, timeout_s: float) -> None:
        """Connect (trying again every half second until ``timeout_s``, or until closed), then view."""
        deadline = time.monotonic() + timeout_s
        while not self._stop.is_set():
            try:
                session = open_session(transport, retry_s=0.0)
                break
            except ConnectionError as error:
                if time.monotonic() > deadline:
                    log.error("viewer: %s; the scan is not shown", error)
                    return
                self._stop.wait(0.5)
        else:
            return
        self.viewer = ScanViewer(session, robot, self.recording, config)
        self.viewer.run(self._stop)

    def close(self, quiet_s: float = 0.5) -> ViewerStats | None:
        """Stop the thread, log what is still in flight (until ``quiet_s`` pass without any),
        close the session and the recording; the viewer's stats (None if it never connected)."""
        self._stop.set()
        self._thread.join()
        viewer = self.viewer
        if viewer is not None:
            viewer.drain(quiet_s)
            viewer.close()
        close_recording(self.recording)
        return viewer.stats if viewer is not None else None
