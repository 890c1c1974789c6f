"""When the base may move: the operator's commands, an e-stop, and the planner's heartbeat (docs/operator.md).

Capture drives the base from its one loop thread, which blocks for a whole leg, so everything
that must stop the base acts from other threads: Zenoh's (an OperatorCommand, the e-stop topic,
a heartbeat) and the watchdog's. Each reason to stop is a *hold* on the :class:`MotionGate`; the
first hold halts the base at once, and capture waits at the gate before every leg. A leg cut short
by a hold is driven again once every hold is released, so a pause or a planner that comes back
does not fail the goal. Holds:

- ``not started``: until ``recompose scan start``, when capture requires a start;
- ``paused``: from ``recompose scan pause`` to ``resume``;
- ``e-stop``: from a true on the e-stop topic until it reads false *and* the operator resumes;
- ``planner silent``: while the planner's heartbeat is older than ``planner_timeout_s`` (released
  by the next heartbeat: the planner is back);
- ``stopped``: ``recompose scan stop``, for good (the planner ends the scan);
- ``shutting down``: capture was told to stop (SIGTERM, SIGINT), for good: the base stops now, not
  after the leg under way.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from common.logs import event
from common.messages import OperatorCommand, OperatorState
from services.capture.ros2.messages import RosMessageError, decode_bool

log = logging.getLogger(__name__)

HOLDS = ("shutting down", "stopped", "e-stop", "paused", "planner silent", "not started")
"""Every reason the base may not move, most serious first (the order they are reported in)."""
FOR_GOOD = frozenset({"shutting down", "stopped"})
"""Holds never released."""
REAL_BASES = ("ros2", "nav2")
"""Bases that move a real robot: a start is required and the planner watched, unless configured otherwise."""
WATCH_PERIOD_S = 0.05
"""How often the watchdog looks at the heartbeat (and halts again a leg that runs under a hold), seconds."""


@dataclass
class SafetyConfig:
    """What may stop the base, besides its own checks (docs/operator.md)."""

    require_start: bool | None = None
    """Hold the base until ``recompose scan start`` (views in place are still taken). None: yes for
    a real base (ros2, nav2), no for the simulator and a hand-held or recorded camera."""
    planner_timeout_s: float | None = None
    """Stop a moving base when the planner's heartbeat has been silent this long, seconds; it drives
    on when the heartbeat is back. 0: never. None: 0.3 for a real base (the base is at rest within
    0.5 s of the planner's death), else 0."""
    e_stop_key: str = "e_stop"
    """Zenoh key of a std_msgs/Bool e-stop topic through zenoh-bridge-ros2dds (behind a bridge with
    namespace ``ns``: ``ns/e_stop``); true stops and holds the base until false and then
    ``recompose scan resume``. "": none."""

    def __post_init__(self) -> None:
        if self.planner_timeout_s is not None and not self.planner_timeout_s >= 0:
            raise ValueError(f"capture.safety.planner_timeout_s must be >= 0, got {self.planner_timeout_s}")

    def resolved(self, base: str) -> tuple[bool, float]:
        """(require_start, planner_timeout_s) for ``base``, the defaults filled in."""
        real = base in REAL_BASES
        require_start = real if self.require_start is None else self.require_start
        timeout = (0.3 if real else 0.0) if self.planner_timeout_s is None else self.planner_timeout_s
        return require_start, timeout


class MotionGate:
    """Whether the base may move now, and every reason it may not (:data:`HOLDS`).

    Thread-safe. ``halt`` (the base's stop, callable from any thread) runs on every new hold, and
    again every :data:`WATCH_PERIOD_S` from :meth:`rehalt` while a leg runs under a hold, so a leg
    that started just as a hold came is stopped too. ``on_change`` runs after every change.
    """

    def __init__(self, halt: Callable[[], None], on_change: Callable[[], None], holds: tuple[str, ...] = ()):
        self._halt, self._on_change = halt, on_change
        self._changed = threading.Condition()
        self._holds = set(holds)
        self._driving = False
        self.closures = 0
        """How many times the gate closed (a leg whose count changed was cut short by a hold)."""

    @property
    def holds(self) -> list[str]:
        with self._changed:
            return [reason for reason in HOLDS if reason in self._holds]

    @property
    def state(self) -> str:
        """running, paused, stopped (by the operator, or capture shutting down), or waiting (held by
        something else than the operator)."""
        holds = self.holds
        if not holds:
            return "running"
        if FOR_GOOD & set(holds):
            return "stopped"
        return "paused" if "paused" in holds else "waiting"

    def hold(self, reason: str) -> None:
        """Hold the base for ``reason``, halting it now."""
        if reason not in HOLDS:
            raise ValueError(f"hold: expected one of {HOLDS}, got {reason!r}")
        with self._changed:
            if reason in self._holds:
                return
            self.closures += not self._holds
            self._holds.add(reason)
        event(log, logging.WARNING, "motion held", reason=reason)
        self._halt()
        self._on_change()

    def release(self, *reasons: str) -> None:
        """Drop these holds (never one of :data:`FOR_GOOD`); the base moves once none is left."""
        with self._changed:
            dropped = self._holds & (set(reasons) - FOR_GOOD)
            if not dropped:
                return
            self._holds -= dropped
            self._changed.notify_all()
        event(log, logging.INFO, "motion hold released", reasons=sorted(dropped), left=self.holds)
        self._on_change()

    def wait_open(self, abandon: Callable[[], bool]) -> bool:
        """Block until no hold is left (True), or a hold for good or ``abandon()`` (False)."""
        with self._changed:
            while self._holds:
                if FOR_GOOD & self._holds or abandon():
                    return False
                self._changed.wait(0.1)
            return True

    def driving(self, active: bool) -> None:
        """Capture says a leg is (or no longer is) under way."""
        with self._changed:
            self._driving = active

    def rehalt(self) -> None:
        """Halt again when a leg runs under a hold (the watchdog's)."""
        with self._changed:
            again = self._driving and bool(self._holds)
        if again:
            self._halt()


class Safety:
    """The gate, fed by the operator's commands, the e-stop topic and the planner's heartbeat.

    ``publish_state`` sends an OperatorState (capture's publisher); ``halt`` stops the base.
    """

    def __init__(self, config: SafetyConfig, base: str, session: zenoh.Session, halt: Callable[[], None],
                 publish_state: Callable[[OperatorState], object]):
        self.require_start, self.planner_timeout_s = config.resolved(base)
        self._publish_state = publish_state
        initial = (("not started",) if self.require_start else ()) + (("planner silent",) if self.planner_timeout_s > 0 else ())
        self.gate = MotionGate(halt, self._changed, initial)  # "planner silent" until its first heartbeat
        self.e_stop_engaged = False
        self.rejected = 0
        self._last_beat: float | None = None
        self._stop = threading.Event()
        self._subscriber = (session.declare_subscriber(config.e_stop_key, self._on_e_stop)
                            if config.e_stop_key else None)
        self._watchdog = threading.Thread(target=self._watch, name="capture-safety", daemon=True)
        self._watchdog.start()
        event(log, logging.INFO, "safety", require_start=self.require_start,
              planner_timeout_s=self.planner_timeout_s, e_stop_key=config.e_stop_key)

    def _changed(self, answered: OperatorCommand | None = None) -> None:
        self._publish_state(OperatorState(state=self.gate.state, holds=self.gate.holds,
                                          answered=answered.command if answered else "",
                                          answered_id=answered.id if answered else ""))

    def on_command(self, command: OperatorCommand) -> None:
        """Carry out an operator's command, then answer it with the state it left."""
        event(log, logging.WARNING if command.command in ("pause", "stop") else logging.INFO, "operator command",
              command=command.command, reason=command.reason)
        if command.command == "start":
            self.gate.release("not started")
        elif command.command == "pause":
            self.gate.hold("paused")
        elif command.command == "resume":
            self.gate.release("paused", *(() if self.e_stop_engaged else ("e-stop",)))
        else:
            self.gate.hold("stopped")
        self._changed(command)

    def on_heartbeat(self, _beat: object) -> None:
        self._last_beat = time.monotonic()

    def _on_e_stop(self, sample: zenoh.Sample) -> None:
        try:
            engaged = decode_bool(sample.payload.to_bytes())
        except RosMessageError as exc:
            self.rejected += 1
            event(log, logging.WARNING, "e-stop message rejected", error=str(exc), count=self.rejected)
            return
        was_engaged, self.e_stop_engaged = self.e_stop_engaged, engaged  # before the hold: a resume now keeps it
        if engaged:
            self.gate.hold("e-stop")
        elif was_engaged:
            event(log, logging.WARNING, "e-stop released: the base moves again after `recompose scan resume`")

    def _watch(self) -> None:
        while not self._stop.wait(WATCH_PERIOD_S):
            if self.planner_timeout_s > 0:
                beat = self._last_beat
                if beat is not None and time.monotonic() - beat <= self.planner_timeout_s:
                    self.gate.release("planner silent")
                else:
                    self.gate.hold("planner silent")
            self.gate.rehalt()

    def close(self) -> None:
        self._stop.set()
        self._watchdog.join()
        if self._subscriber is not None:
            self._subscriber.undeclare()
