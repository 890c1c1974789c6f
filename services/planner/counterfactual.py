"""Counterfactual NBV ablations (issue 18): which view each ablated scorer would have chosen on
the very states of an ``ours`` scan, against the view ``ours`` chose.

An NBV ablation scanned for real drives elsewhere from its first different choice on, so its
figures mix what the ablated part does with where the scan went. Here the scan's recorded scene
states and recompositions are replayed, in order, through the planner's own planning step
(:meth:`ScanLoop.plan`) as ``ours``: the scan's history (points looked at, turns in place,
targets the base failed to reach) grows exactly as it did live, and on every state each ablation
plans too, with its own interest points on the same state, recomposition and history. Its choice
counts as different when its target lies more than ``position_m`` from ours' or turns more than
``heading_deg`` away, or when one of the two ends the scan and the other does not. That ours'
replayed choice is the goal the scan sent is checked on every state (``replayed``): a scan whose
planner restarted, or whose recording is cut, replays only as far as it matches.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from common import keys
from common.codec import decode
from common.messages import NavGoal, NavStatus, Recomposition, RobotPose, SceneState
from services.planner.interest import scene_interest
from services.planner.loop import STRATEGIES, ScanLoop, ScanLoopConfig, decide
from services.planner.methods import NBV_ABLATIONS, method_named
from services.recorder.recording import recorded_messages


@dataclass
class CounterfactualConfig:
    """When two choices are the same view."""

    position_m: float = 0.25
    """Targets further apart than this are different views, metres..."""
    heading_deg: float = 15.0
    """... and so are headings further apart than this, degrees."""


@dataclass
class Counterfactuals:
    """The replay of one scan."""

    states: int = 0
    """States replayed (each one planning step of ours)."""
    replayed: int = 0
    """States on which ours' replayed choice was the goal the scan sent."""
    different: dict[str, int] = field(default_factory=dict)
    """Per ablation, states on which it chose another view than ours."""

    def to_dict(self) -> dict[str, object]:
        return {"states": self.states, "replayed": self.replayed, "different": dict(self.different),
                "share_different": {m: n / self.states if self.states else None for m, n in self.different.items()}}


def same_view(a: RobotPose | None, b: RobotPose | None, config: CounterfactualConfig) -> bool:
    """Whether two chosen targets (None: the scan ends) are the same view."""
    if a is None or b is None:
        return a is None and b is None
    turn = abs((a.yaw - b.yaw + math.pi) % (2 * math.pi) - math.pi)
    return math.hypot(a.x - b.x, a.y - b.y) <= config.position_m and math.degrees(turn) <= config.heading_deg


def _recorded(recording: Path) -> list[tuple[str, object]]:
    """The scan's planning inputs and outputs in recorded order: ("state" | "recomposition" |
    "status" | "goal", message)."""
    kinds = {keys.FUSION_STATE: ("state", SceneState), keys.RECOMPOSITION: ("recomposition", Recomposition),
             keys.NAV_STATUS: ("status", NavStatus), keys.NAV_GOAL: ("goal", NavGoal)}
    events = []
    for message in recorded_messages(recording):
        for key, (kind, message_type) in kinds.items():
            if message.topic.endswith("/" + key):
                events.append((kind, decode(message.payload, message_type)))
    return events


def replay_counterfactuals(recording: Path, surface_samples: Callable[[str], np.ndarray | None] | None,
                           methods: tuple[str, ...] = NBV_ABLATIONS, config: ScanLoopConfig | None = None,
                           settings: CounterfactualConfig | None = None) -> Counterfactuals:
    """Replay an ``ours`` scan's ``recording`` (its recording.mcap) and count, per method of
    ``methods``, the states on which it would have chosen another view (module docstring).
    ``surface_samples`` gives the catalog's canonical surface points (object points)."""
    config = replace(config or ScanLoopConfig(), method="ours")
    settings = settings or CounterfactualConfig()
    loop = ScanLoop(config, perception=None, retrieval=None, surface_samples=surface_samples)
    loop.initial_goal()
    alternatives = {name: method_named(name) for name in methods}
    caches: dict[str, dict] = {name: {} for name in methods}
    result = Counterfactuals(different={name: 0 for name in methods})
    states: dict[int, SceneState] = {}
    sent: dict[int, NavGoal] = {}
    planned: list[tuple[int, RobotPose | None]] = []
    for kind, message in _recorded(recording):
        if kind == "status":
            loop.on_status(message)
        elif kind == "goal":
            sent[message.iteration] = message
        elif kind == "state":
            states[message.iteration] = message
        elif kind == "recomposition" and message.iteration in states and message.iteration > loop.last_iteration:
            state = states.pop(message.iteration)
            loop.last_iteration = state.iteration
            planning, decision = loop.plan(state, message)
            ours = decision.goal.target if decision.goal is not None else None
            for name, method in alternatives.items():
                interest = scene_interest(state, message, planning.frontiers, method, config.interest,
                                          surface_samples, caches[name])
                other = decide(replace(planning, interest=interest), STRATEGIES[method.nbv], config.nbv)
                if not same_view(ours, other.goal.target if other.goal is not None else None, settings):
                    result.different[name] += 1
            goal, _ = loop.next_goal(state, decision)
            result.states += 1
            planned.append((state.iteration + 1, goal.target if goal is not None else None))
            if loop.done is not None:
                break
    result.replayed = sum(1 for iteration, target in planned
                          if same_view(target, sent[iteration].target if iteration in sent else None,
                                       CounterfactualConfig(position_m=0.01, heading_deg=1.0)))
    return result
