"""Retrieval queries and results, their shared steps, and the classical retriever (paper §4.4).

A query is one object's partial cloud (world frame), its refined OBB and its category votes. Every
retriever answers it the same way once it has ranked candidate (model, yaw) hypotheses: the best
model is fitted to the box (:func:`alignment.box_placement`) at the yaw hypothesis whose fit lies
closest to the scan points, refined by ICP against the scan (:mod:`icp`), and reported with its
score and runner-ups. Retrievers differ in where the
candidates come from and which occupancy they are matched against.

The classical retriever (occupancy-only matching) needs no training: candidates are
every catalog model of the categories the votes make likely, matched against the
raw occupancy of the partial scan. It is the bar the learned retriever must beat.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.obb import OBB
from services.retrieval.alignment import Placement, box_placement, unit_points_in_model_axes
from services.retrieval.icp import IcpConfig, plane_fit_error, refine_placement, subsample
from services.retrieval.matching import (
    N_TURNS,
    Hypothesis,
    MatchingConfig,
    category_penalty,
    category_prior,
    prior_candidates,
    rank_hypotheses,
)
from services.retrieval.model_bank import ModelBank
from services.retrieval.occupancy import occupancy_grid, unit_box_coordinates


@dataclass
class ScanQuery:
    """One object to retrieve a model for."""

    points: np.ndarray
    """Partial cloud (N, 3), world frame, metres."""
    obb: OBB
    """The box the model must fit."""
    category_scores: dict[str, float] = field(default_factory=dict)
    """Category votes (the soft prior)."""


@dataclass
class Retrieval:
    """The answer to one query."""

    cad_id: str
    category: str
    placement: Placement
    box: OBB
    """The box the placed model fills."""
    score: float
    """exp(−ranking error) in (0, 1], higher is better (0 error = 1)."""
    runner_ups: list[tuple[str, float]] = field(default_factory=list)
    """(cad id, score) of the next best candidates, best first."""
    icp_rms_m: list[float] = field(default_factory=list)
    """Trimmed RMS scan-to-model distance before each ICP iteration and after the last (m)."""


@dataclass
class RefinementConfig:
    """The steps after ranking, shared by every retriever."""

    icp: IcpConfig = field(default_factory=IcpConfig)
    box_margin: float = 0.1
    """Scan points farther outside the box than this share of its extents are ignored."""
    runner_ups: int = 4
    """Runner-up candidates reported per object."""
    turn_tie_margin: float = 0.02
    """Yaw hypotheses of the best model whose ranking error is within this of its best turn's are
    tied — 10³ occupancy often cannot tell a box-like model's front from its back — and the one
    whose box fit lies closest to the scan points (capped point-to-plane distance) starts ICP;
    negative: no tie-break."""
    fit_cap_m: float = 0.05
    """Cap of each scan point's point-to-plane distance in that tie-break, metres."""


def check_query(query: ScanQuery) -> None:
    """ValueError saying what is wrong with a query no retriever can answer."""
    points = np.asarray(query.points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected (N, 3), got {points.shape}")
    if len(points) == 0:
        raise ValueError("points: the cloud is empty")
    if not np.isfinite(points).all():
        raise ValueError("points: the cloud has non-finite coordinates")
    obb = query.obb
    for name in ("center", "rotation", "extents"):
        if not np.isfinite(np.asarray(getattr(obb, name), dtype=np.float64)).all():
            raise ValueError(f"obb.{name}: expected finite numbers, got {getattr(obb, name)}")
    if np.linalg.norm(obb.rotation) < 1e-9:
        raise ValueError("obb.rotation: zero quaternion")
    if np.any(np.asarray(obb.extents) <= 0):
        raise ValueError(f"obb.extents: expected positive lengths, got {obb.extents}")


def points_in_box(query: ScanQuery, margin: float) -> np.ndarray:
    """The query's points (K, 3) inside its box grown by ``margin`` of the extents.

    A box that holds none of them (a refinement moved it off its cloud) keeps all the points: the
    cloud is still the object's only shape evidence, and one such object must not fail the
    retrieval of the others in its request.
    """
    check_query(query)
    points = np.asarray(query.points, dtype=np.float64)
    local = np.abs(query.obb.to_local(points))
    inside = np.all(local <= np.asarray(query.obb.extents) * (0.5 + margin), axis=1)
    return points[inside] if inside.any() else points


def unit_scan_points(points: np.ndarray, obb: OBB) -> np.ndarray:
    """World points (N, 3) in the box's unit cube (box frame divided by the extents)."""
    return unit_box_coordinates(obb.to_local(points), obb.extents)


def scan_grids(unit_points: np.ndarray, resolution: int) -> np.ndarray:
    """(4, resolution³) raw occupancy of unit-cube scan points in the model axes of turns 0..3."""
    return np.stack([occupancy_grid(unit_points_in_model_axes(unit_points, turn), resolution)
                     for turn in range(N_TURNS)])


def score_of(error: float) -> float:
    """The reported score of a ranking error: exp(−error)."""
    return float(np.exp(-error))


def place_best(bank: ModelBank, hypotheses: list[Hypothesis], query: ScanQuery, points: np.ndarray,
               config: RefinementConfig) -> Retrieval:
    """Fit the best hypothesis to the box, refine it by ICP against ``points`` and report it."""
    best = hypotheses[0]
    extents = bank.extents[best.model]
    turn = best.turn
    tied = np.flatnonzero(best.turn_errors <= best.error + config.turn_tie_margin)
    if len(tied) > 1:
        scan = subsample(points, config.icp.max_scan_points, config.icp.seed)
        turn = int(min(tied, key=lambda t: plane_fit_error(scan, bank.surface_points[best.model],
                                                          bank.surface_normals[best.model],
                                                          box_placement(query.obb, extents, int(t)), config.fit_cap_m)))
    placement = box_placement(query.obb, extents, turn)
    rms = []
    if config.icp.iterations > 0:
        refined = refine_placement(points, bank.surface_points[best.model], extents, placement, config.icp)
        placement, rms = refined.placement, refined.rms_m
    return Retrieval(cad_id=bank.ids[best.model], category=bank.categories[best.model], placement=placement,
                     box=placement.box(extents, query.obb.front_known), score=score_of(best.error),
                     runner_ups=[(bank.ids[h.model], score_of(h.error)) for h in hypotheses[1:1 + config.runner_ups]],
                     icp_rms_m=rms)


@dataclass
class ClassicalConfig:
    """The classical retriever: occupancy-only matching over the prior's categories, then ICP."""

    matching: MatchingConfig = field(default_factory=MatchingConfig)
    refinement: RefinementConfig = field(default_factory=RefinementConfig)


class ClassicalRetriever:
    """Occupancy-only matching against every model of the categories the votes make likely."""

    name = "classical"

    def __init__(self, bank: ModelBank, config: ClassicalConfig | None = None):
        self.bank = bank
        self.config = config or ClassicalConfig()

    def hypotheses(self, query: ScanQuery, points: np.ndarray) -> list[Hypothesis]:
        """Ranked hypotheses of one query whose in-box points are ``points``."""
        prior = category_prior(query.category_scores)
        grids = scan_grids(unit_scan_points(points, query.obb), self.config.matching.occupancy.resolution)
        candidates = prior_candidates(self.bank, prior, self.config.matching)
        return rank_hypotheses(self.bank, candidates, grids, query.obb.extents, query.obb.front_known, category_penalty(self.bank, prior, self.config.matching),
                               self.config.matching)

    def retrieve(self, queries: list[ScanQuery]) -> list[Retrieval]:
        """One retrieval per query, in order (ValueError for a query that cannot be answered)."""
        in_box = [points_in_box(query, self.config.refinement.box_margin) for query in queries]
        return [place_best(self.bank, self.hypotheses(query, points), query, points, self.config.refinement)
                for query, points in zip(queries, in_box, strict=True)]
