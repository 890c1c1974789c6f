"""Ranking (model, yaw) hypotheses: Eq. 12 + the size and category terms."""

from __future__ import annotations

import numpy as np
import pytest

from services.retrieval.matching import (
    MatchingConfig,
    category_penalty,
    category_prior,
    prior_candidates,
    rank_hypotheses,
    size_error,
)
from services.retrieval.model_bank import ModelBank
from services.retrieval.occupancy import occupancy_grid
from services.retrieval.retriever import scan_grids


def _toy_bank() -> ModelBank:
    """Three boxes as occupancy: a chair, a sofa, a lamp (an L-shaped 'chair' to make turns matter)."""
    grids = np.zeros((3, 1000), np.float32)
    chair = np.array([[x, -0.45, z] for x in np.linspace(-0.45, 0.45, 10) for z in np.linspace(-0.45, 0.45, 10)])
    grids[0] = occupancy_grid(chair)  # the back wall, at -y
    grids[1] = occupancy_grid(chair * [1, -1, 1])  # the same wall at +y
    grids[2] = occupancy_grid(np.zeros((1, 3)))
    return ModelBank(catalog_hash="toy", ids=["chair_0", "sofa_0", "lamp_0"], categories=["chair", "sofa", "lamp"],
                     symmetries=["none", "none", "inf"], splits=["train", "train", "test"],
                     extents=np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [0.4, 0.4, 1.5]]), occupancy=grids,
                     surface_points=np.zeros((3, 4, 3), np.float32), surface_normals=np.zeros((3, 4, 3), np.float32))


def test_category_prior_normalises_positive_votes():
    assert category_prior({"chair": 3.0, "sofa": 1.0, "bed": 0.0}) == {"chair": 0.75, "sofa": 0.25}
    assert category_prior({}) == {} and category_prior({"chair": -1.0}) == {}


def test_prior_candidates_are_the_likely_categories_and_fall_back_to_all():
    bank = _toy_bank()
    config = MatchingConfig(candidate_min_prior=0.05)
    assert prior_candidates(bank, {"chair": 1.0}, config).tolist() == [0]  # no confusion table: sofa only if voted
    assert prior_candidates(bank, {"chair": 0.9, "sofa": 0.1}, config).tolist() == [0, 1]
    assert prior_candidates(bank, {"chair": 0.97, "sofa": 0.03}, config).tolist() == [0]
    assert prior_candidates(bank, {"lamp": 1.0}, config).tolist() == [2]
    assert prior_candidates(bank, {}, config).tolist() == [0, 1, 2]
    assert prior_candidates(bank, {"window": 1.0}, config).tolist() == [0, 1, 2]


def test_category_penalty_is_minus_log_prior_floored():
    bank = _toy_bank()
    penalty = category_penalty(bank, {"chair": 0.5, "sofa": 0.5}, MatchingConfig(category_floor=0.01))
    np.testing.assert_allclose(penalty, [np.log(2), np.log(2), -np.log(0.01)])
    np.testing.assert_allclose(category_penalty(bank, {}, MatchingConfig()), 0.0)


def test_size_error_by_turn():
    errors = size_error(np.array([2.0, 1.0, 1.0]), np.array([[1.0, 2.0, 1.0]]))
    np.testing.assert_allclose(errors[0], [2 * np.log(2) / 3, 0.0, 2 * np.log(2) / 3, 0.0])


def test_the_turn_that_matches_the_grid_wins_and_the_prior_can_be_overruled():
    bank = _toy_bank()
    wall_at_plus_y = np.array([[x, 0.45, z] for x in np.linspace(-0.45, 0.45, 10) for z in np.linspace(-0.45, 0.45, 10)])
    grids = scan_grids(wall_at_plus_y, 10)
    # the scan's wall is at +y of the box: turn 2 puts the chair's back (-y) there; the sofa fits at turn 0
    no_prior = np.zeros(3)
    ranked = rank_hypotheses(bank, np.array([0, 1]), grids, np.ones(3), False, no_prior)
    assert {(h.model, h.turn) for h in ranked} == {(0, 2), (1, 0)}
    assert all(h.occupancy_error == pytest.approx(0.0) for h in ranked)
    front_known = rank_hypotheses(bank, np.array([0, 1]), grids, np.ones(3), True, no_prior)
    assert front_known[0].model == 1 and front_known[0].error == pytest.approx(0.0)
    assert front_known[1].model == 0 and front_known[1].error > 0.1  # the chair must face -y: it cannot fit
    voted_chair = category_penalty(bank, {"chair": 0.9, "sofa": 0.1}, MatchingConfig())
    overruled = rank_hypotheses(bank, np.array([0, 1]), grids, np.ones(3), True, voted_chair)
    assert overruled[0].model == 1  # the shape beats a 0.9 vote for chair
