"""Watching a scan from outside: progress, timing on the critical path, and memory (SC).

The demo and eval runners attach a :class:`ScanMonitor` to the stack's router. It decodes the
loop's own messages (NavGoal, ViewDone, Recomposition, ScanDone, and the localisation
corrections the report's ATE is computed from) to show a live progress line
and to time the compute on the loop's critical path — from each ViewDone to the next NavGoal
(fusion's per-view work, the experts, the NBV); simulated rendering and motion are not compute —
and samples the summed PSS of every service process (shared libraries count once) for SC.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import psutil

from common import keys
from common.codec import MessageError, decode
from common.config import TransportConfig
from common.messages import Health, LocalisationCorrection, NavGoal, Recomposition, ScanDone, ViewDone
from common.transport import Bus, open_session

ROUTES = {keys.NAV_GOAL: NavGoal, keys.VIEW: ViewDone, keys.RECOMPOSITION: Recomposition,
          keys.SCAN_DONE: ScanDone, keys.LOCALISATION: LocalisationCorrection}
SCAN_END_ANSWER = "ask:" + keys.SCAN_DONE
"""The inbox route of the planner's answers to the monitor's queries for the scan's end."""
HEALTH = "health"
"""The inbox route of every service's Health."""
RECOVERY_COUNTERS = ("views_retaken", "goals_resent", "states_recovered", "views_resent",
                     "views_refused_incomplete", "restored_announced", "scan_end_queried", "rejected",
                     "expired", "expert_failures", "checkpoint_fallbacks", "checkpoint_failures",
                     "write_failures", "writes_recovered", "unsegmented_frames", "steps_held",
                     "freezes_announced", "duplicate_frames", "segment_calls_made_again",
                     "final_recomposition_queried", "final_recomposition_missing")
"""The Health counters that say a service retried, recovered or refused something (report.json's
``recovered``)."""


@dataclass
class ScanProgress:
    """What the monitor has seen so far."""

    views: list[ViewDone] = field(default_factory=list)
    goals: list[NavGoal] = field(default_factory=list)
    corrections: dict[int, LocalisationCorrection] = field(default_factory=dict)
    """Fusion's localisation correction after each view, by iteration (the latest sent for it)."""
    objects: int = 0
    """Objects in the latest recomposition."""
    done: ScanDone | None = None
    scan_end_by_query: bool = False
    """Whether the scan's end came as an answer to the monitor's query (its message was lost)."""
    restarts: dict[str, int] = field(default_factory=dict)
    """Service restarts during the scan, by service label (the launcher's count)."""
    recovered: dict[str, dict[str, int]] = field(default_factory=dict)
    """What each service retried, recovered or refused (RECOVERY_COUNTERS of its Health, summed over its
    restarts), by service and instance."""
    latest_recomposition: int = -1
    """Iteration of the latest recomposition seen."""
    peak_pss_bytes: int = 0
    """Peak of the summed PSS of the service processes."""
    peak_rss_bytes: dict[str, int] = field(default_factory=dict)
    """Per-service peak RSS."""
    started: float = field(default_factory=time.monotonic)

    def record_health(self, health: Health, banked: dict[str, dict[str, int]], uptimes: dict[str, float]) -> str:
        """Take one Health into :attr:`recovered`: a service's counters start again at a restart
        (its uptime goes back), so what its earlier run counted is ``banked`` and added. Returns
        the service's label (``service/instance``)."""
        label = f"{health.service}/{health.instance}"
        current = {name: int(health.counters.get(name, 0)) for name in RECOVERY_COUNTERS}
        if health.uptime_s < uptimes.get(label, 0.0):
            previous = self.recovered.get(label, {})
            banked[label] = {name: previous.get(name, 0) for name in RECOVERY_COUNTERS}
        uptimes[label] = health.uptime_s
        earlier = banked.get(label, {})
        total = {name: current[name] + earlier.get(name, 0) for name in RECOVERY_COUNTERS}
        self.recovered[label] = {name: count for name, count in total.items() if count}
        return label

    def record(self, msg: NavGoal | ViewDone | Recomposition | ScanDone | LocalisationCorrection) -> None:
        """Take one of the loop's messages into account.

        A goal resent (its answer was lost) is one goal, decided when first sent; a view captured
        again for it replaces the earlier one.
        """
        if isinstance(msg, ViewDone):
            self.views = sorted([v for v in self.views if v.iteration != msg.iteration] + [msg],
                                key=lambda view: view.iteration)
        elif isinstance(msg, NavGoal):
            if all(goal.iteration != msg.iteration for goal in self.goals):
                self.goals.append(msg)
        elif isinstance(msg, ScanDone):
            self.done = msg
        elif isinstance(msg, LocalisationCorrection):
            self.corrections[msg.iteration] = msg
        elif msg.iteration >= self.latest_recomposition:
            self.latest_recomposition = msg.iteration
            self.objects = len(msg.objects)

    @property
    def compute_s(self) -> float:
        """Critical-path compute, seconds: for every view k, from ViewDone k to NavGoal k+1 (or to
        ScanDone after the last view), paired by iteration, not by arrival order."""
        return self.compute_s_until(self.views[-1].iteration) if self.views else 0.0

    def compute_s_until(self, iteration: int) -> float:
        """:attr:`compute_s` over the views up to ``iteration`` (the work after view ``iteration``
        included: its recomposition is made before the next goal)."""
        goals = {goal.iteration: goal.header.stamp for goal in self.goals}
        total = 0.0
        for view in self.views:
            if view.iteration > iteration:
                break
            if view.iteration + 1 in goals:
                total += max(0.0, goals[view.iteration + 1] - view.header.stamp)
            elif self.done is not None and view.iteration == self.views[-1].iteration:
                total += max(0.0, self.done.header.stamp - view.header.stamp)
        return total

    @property
    def meters(self) -> float:
        return self.views[-1].odometry.distance_m if self.views else 0.0

    @property
    def motion_s(self) -> float:
        return self.views[-1].odometry.motion_s if self.views else 0.0

    def line(self) -> str:
        """One progress line."""
        elapsed = time.monotonic() - self.started
        iteration = self.views[-1].iteration if self.views else -1
        return (f"iteration {iteration:3d} | views {len(self.views):3d} | {self.meters:6.1f} m | "
                f"objects {self.objects:3d} | {elapsed:6.1f} s | SC {self.peak_pss_bytes / 1e9:.2f} GB")


class ScanMonitor:
    """Subscribes to one robot's loop topics and samples the services' memory."""

    def __init__(self, endpoint: str, robot: str, scan: str, pids: dict[str, int] | None = None,
                 sample_period_s: float = 0.5, scan_end_query_period_s: float = 3.0):
        """``scan_end_query_period_s``: while the scan runs, the planner is asked for the scan's end
        this often (it serves its ScanDone once sent), so a lost ScanDone cannot leave the runner
        waiting for ever."""
        self.progress = ScanProgress()
        self._bus = Bus(open_session(TransportConfig(connect=[endpoint])), robot, scan)
        for topic in ROUTES:
            self._bus.subscribe(keys.topic(robot, topic), topic, capacity=64)
        self._bus.subscribe(f"{keys.ROOT}/health/**", HEALTH, capacity=64)
        self._banked: dict[str, dict[str, int]] = {}
        self._uptimes: dict[str, float] = {}
        self._scan_done_key = keys.topic(robot, keys.SCAN_DONE)
        self._query_period_s = scan_end_query_period_s
        self._next_query = time.monotonic() + scan_end_query_period_s
        self._scan = scan
        self._pids = dict(pids or {})
        self._period = sample_period_s
        self._stop = threading.Event()
        self._memory = threading.Thread(target=self._sample_memory, daemon=True, name="monitor-memory")
        self._memory.start()

    def set_pids(self, pids: dict[str, int]) -> None:
        """The service processes to measure (they change when one is restarted)."""
        self._pids = dict(pids)

    def _sample_memory(self) -> None:
        while not self._stop.wait(self._period):
            total = 0
            for label, pid in list(self._pids.items()):
                try:
                    info = psutil.Process(pid).memory_full_info()
                except (psutil.Error, OSError):
                    continue
                total += getattr(info, "pss", info.rss)
                self.progress.peak_rss_bytes[label] = max(self.progress.peak_rss_bytes.get(label, 0), info.rss)
            self.progress.peak_pss_bytes = max(self.progress.peak_pss_bytes, total)

    def poll(self, timeout_s: float = 0.2) -> bool:
        """Handle one message if any arrives within ``timeout_s`` (asking for the scan's end when
        it is time to); True once the scan is done."""
        if self.progress.done is None and time.monotonic() >= self._next_query:
            self._next_query = time.monotonic() + self._query_period_s
            self._bus.ask(self._scan_done_key, SCAN_END_ANSWER, timeout_s=min(2.0, self._query_period_s))
        self._handle(timeout_s)
        return self.progress.done is not None

    def drain(self, quiet_s: float = 0.5, health_s: float = 3.0) -> None:
        """Handle what is still in flight after ScanDone (the last view's correction may trail it),
        until none of the loop's messages has come for ``quiet_s`` and every service seen so far has
        sent one more Health (its counters as the scan ended: a recovery in its last seconds), or
        ``health_s`` has passed."""
        started = quiet_since = time.monotonic()
        waiting = set(self._uptimes)
        while True:
            now = time.monotonic()
            loop_quiet = now - quiet_since >= quiet_s
            if loop_quiet and (not waiting or now - started >= health_s):
                return
            label = self._handle(0.1)
            if label is True:
                quiet_since = time.monotonic()
            elif label:
                waiting.discard(label)

    def _handle(self, timeout_s: float) -> bool | str:
        """Take one delivery into account if one arrives within ``timeout_s``: True when one of the
        loop's messages did, a Health's service label when one did, else False."""
        delivery = self._bus.inbox.get(timeout=timeout_s)
        if delivery is None:
            return False
        if delivery.route == HEALTH:
            try:
                health = decode(delivery.payload, Health)
            except MessageError:
                return False
            return self.progress.record_health(health, self._banked, self._uptimes)
        answer = delivery.route == SCAN_END_ANSWER
        try:
            msg = decode(delivery.payload, ScanDone if answer else ROUTES[delivery.route])
        except MessageError:
            return True
        if msg.header.scan != self._scan or (answer and self.progress.done is not None):
            return True
        self.progress.scan_end_by_query |= answer
        self.progress.record(msg)
        return True

    def close(self) -> None:
        self._stop.set()
        self._memory.join(timeout=2)
        self._bus.close()
