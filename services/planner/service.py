"""The planner service: the brain of one robot's scan (docs/architecture.md, the scan-loop protocol).

It starts the scan with goal 0 (capture in place) once capture, fusion and at least one worker of
each expert pool are alive, then on every SceneState k publishes Recomposition(k), Interest(k)
and NavGoal(k+1) or ScanDone. On start it first asks fusion for its latest state (a Zenoh query
on ``fusion/state``), so a restarted planner resumes the scan where it stood instead of sending
goal 0 again. It does not start while a peer speaks another message schema (common.schema).
NavStatus "failed" marks a target to avoid; a goal no NavStatus answers is sent
again after ``goal_resend_s``, and a view whose SceneState does not come within
``state_watchdog_s`` is taken from fusion's latest state, or taken again — at once when fusion
publishes a state older than that view (a restarted fusion announces the state it restored). A heartbeat goes out
every ``heartbeat_period_s`` from a thread of its own (capture stops a moving base when it falls
silent), and an operator's ``recompose scan stop`` ends the scan (ScanDone). Once sent, the
ScanDone is also served on its own key (a queryable on ``scan/done``), so the recorder and the
runner, which query it while they wait, cannot miss the scan's end; so is the latest
Recomposition (a queryable on ``recomposition``), which the recorder asks for when the scan's
final one did not reach it before the ScanDone. The algorithms live
in :mod:`services.planner.loop` and the modules it uses.
"""
from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common import keys, schema
from common.catalog import Catalog
from common.codec import MessageError, decode
from common.config import service_config
from common.logs import event
from common.messages import NavGoal, NavStatus, OperatorCommand, Recomposition, ScanDone, SceneState
from common.runtime import Service
from common.transport import alive_now
from services.planner.loop import LoopStep, ScanLoop, ScanLoopConfig, describe
from services.planner.methods import method_named


@dataclass
class PlannerConfig(ScanLoopConfig):
    """The planner's config section: the scan loop's, plus how the service starts."""

    catalog: str = ""
    """CAD catalog root for the object points ("" = the default cache dir)."""
    start_check_period_s: float = 0.5
    """How often to check whether the stack is up before goal 0, seconds."""
    state_query_timeout_s: float = 2.0
    """How long to wait for fusion's latest state when (re)starting, seconds."""
    rpc_attempts: int = 2
    """Attempts per expert call (each on another worker when there is one)."""
    rpc_hedge_after_s: float | None = None
    """Ask another worker too when an expert call's worker has not answered within this long,
    seconds; the first answer wins (None: only once the first attempt failed). Worth setting where
    workers can hang and spare ones exist: it doubles the work of calls slower than this."""
    goal_resend_s: float = 5.0
    """A NavGoal that no NavStatus has answered after this long is sent again, seconds: a goal, or
    its answers, published before their routes existed are otherwise lost for good (capture
    answers a repeat of its last goal by sending that view's frames again). A "moving" status
    starts the wait again; only "reached" or "failed" ends it (a capture killed on the way)."""
    expert_wait_s: float = 120.0
    """A scene state that comes while an expert pool has no live worker (one restarting) waits this
    long for one before the step goes on without that expert, seconds: a restart must not cost
    the recomposition its objects."""
    state_watchdog_s: float = 60.0
    """After capture answered goal k, SceneState k must come within this long, seconds. Otherwise
    the planner asks fusion for its latest state: if fusion has view k (its state was lost on the
    way) the scan goes on from it; if not (a fusion restarted mid-view loses that view's frames),
    goal k is sent again and capture sends the view's frames again. The last resort: a restarted
    fusion's announced state says so within seconds (PlannerService.view_missing)."""
    heartbeat_period_s: float = 0.1
    """Seconds between the planner's heartbeats; capture stops a moving base when they stop
    (capture.safety.planner_timeout_s)."""


def catalog_samples(catalog: Catalog, count: int) -> Callable[[str], np.ndarray | None]:
    """``cad_id -> `` canonical surface points (count, 3), None for a model the catalog lacks."""

    def samples(cad_id: str) -> np.ndarray | None:
        try:
            catalog.get(cad_id)
        except KeyError:
            return None
        return catalog.surface_points(cad_id, count)

    return samples


class PlannerService(Service):
    """Per-robot scan loop over the expert pools."""

    name = "planner"
    per_robot = True

    def configure(self) -> None:
        self.config = service_config(self.deployment, "planner", PlannerConfig)
        method = method_named(self.config.method)
        experts = {"attempts": self.config.rpc_attempts, "hedge_after_s": self.config.rpc_hedge_after_s}
        self.perception = self.pool("perception", **experts)
        self.retrieval = self.pool("retrieval", **experts)
        samples = None
        if method.object_points:
            catalog = Catalog.load(Path(self.config.catalog) if self.config.catalog else None)
            samples = catalog_samples(catalog, self.config.interest.objects.cad_samples)
            if catalog.models:
                samples(catalog.models[0].id)  # loads trimesh now (~3 s), not on the first view's critical path
        self.loop = ScanLoop(self.config, self.perception, self.retrieval, samples)
        self.goals = self.publisher(keys.NAV_GOAL)
        self.recompositions = self.publisher(keys.RECOMPOSITION, large=True)
        self.recomposition_sent: Recomposition | None = None
        """The latest Recomposition published, also served on its topic: a recorder that missed the
        scan's final one (a router restart) asks for it before it writes the scan's outputs."""
        self.serve_latest(keys.RECOMPOSITION, lambda: self.recomposition_sent)
        self.interests = self.publisher(keys.INTEREST, large=True)
        self.scan_done = self.publisher(keys.SCAN_DONE)
        self.done_sent: ScanDone | None = None
        """The scan's end once published, also served on its topic: a recorder or runner that
        missed the message asks for it (a router restart, a subscriber reconnecting)."""
        self.serve_latest(keys.SCAN_DONE, lambda: self.done_sent)
        self.subscribe(keys.FUSION_STATE, SceneState, self.on_state, capacity=4)
        self.subscribe(keys.NAV_STATUS, NavStatus, self.on_status, capacity=64)
        self.subscribe(keys.OPERATOR_COMMAND, OperatorCommand, self.on_operator, capacity=8, any_scan=True)
        self.beat(keys.PLANNER_HEARTBEAT, self.config.heartbeat_period_s)
        self.started_scan = False
        self.unanswered: tuple[NavGoal, float] | None = None
        """The last goal sent and when, until a NavStatus of its iteration arrives."""
        self.last_goal: NavGoal | None = None
        self.awaiting_state: tuple[NavGoal, float] | None = None
        """The goal capture has answered and when, until the SceneState of its view arrives."""
        self.held: tuple[SceneState, float] | None = None
        """A state whose step waits for an expert worker, and since when (see hold_for_experts)."""
        self.every(min(self.config.state_watchdog_s / 4, 5.0), self.check_state_arrives)
        self.every(self.config.start_check_period_s, self.step_held)
        self.every(self.config.start_check_period_s, self.check_start)
        self.every(self.config.goal_resend_s / 4, self.resend_unanswered_goal)
        event(self.log, logging.INFO, "configured", method=self.config.method, max_views=self.config.max_views)

    def check_start(self) -> None:
        """Resume from fusion's latest state, or send goal 0 once the stack is up."""
        if self.started_scan:
            return
        missing = [s for s in ("capture", "fusion")
                   if not alive_now(self.bus.session, keys.robot_alive(self.robot, s), timeout_s=0.5)]
        missing += [pool.service for pool in (self.perception, self.retrieval) if not pool.workers()]
        if missing:
            self.counters["waiting_for_stack"] += 1
            return
        conflicts = schema.mismatches(self.bus.session)
        if conflicts:
            self.counters["schema_conflicts"] += 1
            if self.counters["schema_conflicts"] in (1, 20) or self.counters["schema_conflicts"] % 120 == 0:
                event(self.log, logging.ERROR, "not starting the scan: peers speak another message schema "
                      "(upgrade robot and workstation together)", conflicts="; ".join(conflicts))
            return
        latest = self.latest_state()
        if latest is not None:
            event(self.log, logging.INFO, "resuming from fusion's latest state", iteration=latest.iteration)
            self.on_state(latest)
            return
        self.started_scan = True
        self.send_goal(self.loop.initial_goal())
        event(self.log, logging.INFO, "scan started: goal 0 (capture in place)")

    def send_goal(self, goal: NavGoal) -> None:
        self.goals.put(goal)
        self.unanswered = (goal, time.monotonic())
        self.last_goal = goal

    def on_status(self, status: NavStatus) -> None:
        if self.unanswered is not None and status.iteration == self.unanswered[0].iteration:
            # "reached"/"failed" answer the goal; "moving" says it is under way (capture says so on every
            # leg), so the wait starts again: a capture that dies on the way falls silent and gets it again
            self.unanswered = None if status.state != "moving" else (self.unanswered[0], time.monotonic())
        if self.last_goal is not None and status.iteration == self.last_goal.iteration and status.state != "moving":
            self.awaiting_state = (self.last_goal, time.monotonic())
        self.loop.on_status(status)

    def check_state_arrives(self) -> None:
        """The state watchdog (see ``state_watchdog_s``)."""
        if self.awaiting_state is None or self.loop.done is not None:
            return
        goal, since = self.awaiting_state
        if time.monotonic() - since < self.config.state_watchdog_s:
            return
        latest = self.latest_state()
        if latest is not None and latest.iteration >= goal.iteration:
            self.counters["states_recovered"] += 1
            event(self.log, logging.WARNING, "scene state lost on the way; taken from fusion", iteration=latest.iteration)
            self.on_state(latest)
            return
        self.counters["views_retaken"] += 1
        event(self.log, logging.WARNING, "no scene state for the view: sending its goal again", iteration=goal.iteration,
              fusion_has=None if latest is None else latest.iteration)
        self.awaiting_state = (goal, time.monotonic())
        self.send_goal(goal)

    def view_missing(self, state: SceneState) -> bool:
        """Whether ``state`` is older than the view capture has answered: fusion says it lacks that
        view (a restarted fusion announces its restored state; a view whose first frames it never
        got is refused with its latest state), so the view's goal is sent again now (capture sends
        the view's frames again) instead of after ``state_watchdog_s``."""
        if self.awaiting_state is None or self.loop.done is not None:
            return False
        goal = self.awaiting_state[0]
        if state.header.scan != self.scan or state.iteration >= goal.iteration:
            return False
        self.counters["views_retaken"] += 1
        event(self.log, logging.WARNING, "fusion lacks the view: sending its goal again", iteration=goal.iteration,
              fusion_has=state.iteration)
        self.awaiting_state = (goal, time.monotonic())
        self.send_goal(goal)
        return True

    def hold_for_experts(self, state: SceneState) -> bool:
        """Whether to hold the step of ``state`` because an expert pool has no live worker (see
        ``expert_wait_s``); a held state is stepped by :meth:`step_held` once one is back (a newer
        state replaces it, the wait runs from the first)."""
        missing = [pool.service for pool in (self.perception, self.retrieval) if not pool.workers()]
        now = time.monotonic()
        since = self.held[1] if self.held is not None else now
        if not missing or now - since >= self.config.expert_wait_s:
            if missing:
                event(self.log, logging.WARNING, "no expert worker came back: stepping without it",
                      missing=missing, waited_s=round(now - since, 1))
            self.held = None
            return False
        if self.held is None:
            self.counters["steps_held"] += 1
            event(self.log, logging.WARNING, "no live expert worker: holding the step until one is back",
                  iteration=state.iteration, missing=missing)
        self.held = (state, since)
        return True

    def step_held(self) -> None:
        """Step a state held for an expert worker (see :meth:`hold_for_experts`)."""
        if self.held is not None:
            self.on_state(self.held[0])

    def on_operator(self, command: OperatorCommand) -> None:
        """An operator's stop ends the scan: ScanDone now, and no goal after it (capture has
        stopped the base and holds it); the other commands are capture's."""
        if command.command != "stop":
            return
        done = self.loop.stop(f"stopped by the operator{': ' + command.reason if command.reason else ''}")
        if done is None:
            return
        self.unanswered = None
        self.started_scan = True
        self.end_scan(done)
        event(self.log, logging.WARNING, "scan done", done=done.reason, views=done.iterations)

    def end_scan(self, done: ScanDone) -> None:
        """Publish the scan's end and serve it from now on."""
        self.scan_done.put(done)
        self.done_sent = done

    def resend_unanswered_goal(self) -> None:
        if self.unanswered is None or time.monotonic() - self.unanswered[1] < self.config.goal_resend_s:
            return
        goal = self.unanswered[0]
        self.counters["goals_resent"] += 1
        event(self.log, logging.WARNING, "no status for goal; sending it again", iteration=goal.iteration)
        self.send_goal(goal)

    def latest_state(self) -> SceneState | None:
        """Fusion's latest SceneState of this scan, if it has one."""
        replies = self.bus.session.get(keys.topic(self.robot, keys.FUSION_STATE),
                                       timeout=self.config.state_query_timeout_s)
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                state = decode(reply.ok.payload.to_bytes(), SceneState)
            except MessageError as exc:
                self.counters["rejected"] += 1
                event(self.log, logging.WARNING, "bad state reply", error=str(exc))
                continue
            if state.header.scan == self.scan:
                return state
        return None

    def on_state(self, state: SceneState) -> None:
        self.started_scan = True
        if self.view_missing(state):
            return
        if self.hold_for_experts(state):
            return
        if self.awaiting_state is not None and state.iteration >= self.awaiting_state[0].iteration:
            self.awaiting_state = None
        step = self.loop.on_state(state)
        if step is None:
            self.counters["states_ignored"] += 1
            return
        if self.stopping:  # its expert calls were cancelled: not a step to act on
            event(self.log, logging.INFO, "stopping: step not published", iteration=state.iteration)
            return
        self.publish(step)

    def publish(self, step: LoopStep) -> None:
        self.recompositions.put(step.recomposition)
        self.recomposition_sent = step.recomposition
        self.interests.put(step.interest)
        if step.goal is not None:
            self.send_goal(step.goal)
        if step.done is not None:
            self.end_scan(step.done)
        self.counters["expert_failures"] += len(step.failures)
        self.counters["loop_own_ms_total"] += int(round(step.own_s * 1e3))
        event(self.log, logging.WARNING if step.failures else logging.INFO,
              "scan done" if step.done is not None else "next view", **describe(step))
