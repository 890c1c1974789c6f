"""Ranking candidate models by how well they fit a scan in its box (paper §4.4, Eqs. 12–13).

Every (candidate model, yaw hypothesis) pair gets one error, lower is better:

- the occupancy matching error of Eq. 12 between the model's canonical grid and the scan's grid
  seen in the model's axes under that yaw (raw scan occupancy for the classical path, the decoded
  complete occupancy for the learned one);
- a size term (ours): the mean |log| ratio between the box extents seen in the model's axes and
  the model's real extents. Eq. 12 compares grids normalised to the box, so without it a model
  stretched to twice its size, or turned so its width spans the box's depth, would cost nothing;
  catalog models have real sizes, and the box measures one;
- a category term (ours): −log of the category prior (the segmenter's votes), floored, so the
  prior is soft — shape and size can overrule a wrong or uncertain label.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.retrieval.alignment import extents_in_model_axes, quarter_turns
from services.retrieval.model_bank import ModelBank
from services.retrieval.occupancy import OccupancyConfig, matching_error

N_TURNS = 4
"""Yaw hypotheses a scan grid stack holds, turns 0..3."""


@dataclass
class MatchingConfig:
    """How candidates are ranked."""

    occupancy: OccupancyConfig = field(default_factory=OccupancyConfig)
    size_weight: float = 0.3
    """Weight of the size term (mean |log extents ratio|) against Eq. 12."""
    category_weight: float = 0.05
    """Weight of the category term (−log prior) against Eq. 12."""
    category_floor: float = 0.02
    """Smallest prior probability a category is given in the category term."""
    candidate_min_prior: float = 0.05
    """Models are searched only in categories the prior gives at least this much."""


@dataclass
class Hypothesis:
    """A candidate model at its best yaw hypothesis."""

    model: int
    """Index into the model bank."""
    turn: int
    """Quarter turns of the model in the box frame (alignment.quarter_turns)."""
    error: float
    """Total ranking error (Eq. 12 + size + category terms), lower is better."""
    occupancy_error: float
    """The Eq. 12 part alone."""
    turn_errors: np.ndarray = field(default_factory=lambda: np.full(N_TURNS, np.inf))
    """(4,) total error of the model at each turn (inf where the turn is not a hypothesis)."""


def category_prior(category_scores: dict[str, float]) -> dict[str, float]:
    """Category votes normalised to probabilities; empty when there are no positive votes."""
    positive = {c: float(s) for c, s in category_scores.items() if np.isfinite(s) and s > 0}
    total = sum(positive.values())
    return {c: s / total for c, s in positive.items()} if total > 0 else {}


def prior_candidates(bank: ModelBank, prior: dict[str, float], config: MatchingConfig) -> np.ndarray:
    """Bank indices of the models of every category the prior gives at least ``candidate_min_prior``.

    Every model when there are no votes or none of those categories is in the catalog. Which
    categories a segmenter confuses is for its distribution to say: the retriever knows no table.
    """
    allowed = {category for category, probability in prior.items() if probability >= config.candidate_min_prior}
    chosen = [i for i, category in enumerate(bank.categories) if category in allowed]
    return np.array(chosen, dtype=np.int64) if chosen else np.arange(len(bank.ids))


def category_penalty(bank: ModelBank, prior: dict[str, float], config: MatchingConfig) -> np.ndarray:
    """(M,) −log of each model's category prior, floored; zeros without a prior."""
    if not prior:
        return np.zeros(len(bank.ids))
    probability = np.array([prior.get(category, 0.0) for category in bank.categories])
    return -np.log(np.maximum(probability, config.category_floor))


def size_error(box_extents: np.ndarray, model_extents: np.ndarray) -> np.ndarray:
    """(C, 4) mean |log(box extents in model axes / model extents)| of models (C, 3) per turn."""
    model_extents = np.asarray(model_extents, dtype=np.float64)
    if model_extents.ndim != 2 or model_extents.shape[1] != 3:
        raise ValueError(f"model_extents: expected (C, 3), got {model_extents.shape}")
    per_turn = np.stack([extents_in_model_axes(box_extents, turn) for turn in range(N_TURNS)])
    return np.mean(np.abs(np.log(per_turn[None, :, :] / model_extents[:, None, :])), axis=-1)


def turn_mask(bank: ModelBank, candidates: np.ndarray, front_known: bool) -> np.ndarray:
    """(C, 4) True where a turn is a distinct hypothesis for the candidate's symmetry."""
    mask = np.zeros((len(candidates), N_TURNS), dtype=bool)
    for row, model in enumerate(candidates):
        mask[row, list(quarter_turns(bank.symmetries[model], front_known))] = True
    return mask


def rank_hypotheses(bank: ModelBank, candidates: np.ndarray, scan_grids: np.ndarray, box_extents: np.ndarray,
                    front_known: bool, penalty: np.ndarray, config: MatchingConfig | None = None,
                    extra_error: np.ndarray | None = None) -> list[Hypothesis]:
    """Each candidate at its best turn, best first.

    ``candidates`` (C,) bank indices; ``scan_grids`` (4, cells) the scan's occupancy in the model
    axes of turns 0..3; ``box_extents`` (3,) metres; ``penalty`` (M,) the category term per model;
    ``extra_error`` (C, 4) a further error per candidate and turn (the learned path's embedding term).
    """
    config = config or MatchingConfig()
    candidates = np.asarray(candidates, dtype=np.int64)
    scan_grids = np.asarray(scan_grids, dtype=np.float32)
    if scan_grids.shape != (N_TURNS, bank.occupancy.shape[1]):
        raise ValueError(f"scan_grids: expected ({N_TURNS}, {bank.occupancy.shape[1]}), got {scan_grids.shape}")
    if len(candidates) == 0:
        return []
    occupancy = matching_error(bank.occupancy[candidates][:, None, :], scan_grids[None, :, :], config.occupancy)
    total = (occupancy + config.size_weight * size_error(box_extents, bank.extents[candidates])
             + config.category_weight * penalty[candidates][:, None])
    if extra_error is not None:
        total = total + extra_error
    total = np.where(turn_mask(bank, candidates, front_known), total, np.inf)
    best_turn = np.argmin(total, axis=1)
    rows = np.arange(len(candidates))
    order = np.argsort(total[rows, best_turn], kind="stable")
    return [Hypothesis(model=int(candidates[r]), turn=int(best_turn[r]), error=float(total[r, best_turn[r]]),
                       occupancy_error=float(occupancy[r, best_turn[r]]), turn_errors=total[r]) for r in order]
