"""The learned retriever (paper §4.4, Fig. 7): embedding top-k, decoded-occupancy matching, ICP.

Per query, the scan in its box's unit cube is encoded once per yaw hypothesis (the four quarter
turns; the network was trained on scans in their models' axes, so one of the four is what it
knows), each from ``scan_subsets`` random point subsets whose embeddings and decoded occupancies
are averaged. A model's similarity is the best over the turns its symmetry and ``front_known``
allow, plus a soft category-prior term; the ``top_k`` most similar models of the whole catalog
are then ranked, per (model, turn), by Eq. 12 against the *decoded* complete occupancy of the
turn — united with the cells the scan itself occupies, so the decoder completes the scan rather
than overrides it — plus the size and category terms of :mod:`.matching` and an embedding term
``similarity_weight`` × (1 − cosine similarity at that turn); the best is fitted to the box and
refined by ICP.

Measured on held-out scans of test-split models (300, pose-estimate boxes, front unknown; see
``recompose bench retrieval`` and the model card): Eq. 12 alone over the top-8 picks the right
model less often (0.66) than the embedding's top-1 (0.79) — at 10³ cells many variants of a
family look alike — and the decoded occupancy alone, without the observed cells, less still
(0.48); with the embedding term both signals count and the pipeline reaches 0.85.

Why k = 8: candidates cost little (a 10³ grid comparison per turn; only the winner gets ICP),
so k is set by accuracy: the right model is in the embedding's top-1 / 2 / 4 / 8 for 0.80 /
0.93 / 0.99 / 1.00 of those scans (0.79 / 0.92 / 0.97 / 0.997 without the category vote), so 8
is where recall saturates; with the embedding term in the ranking a larger k no longer costs
accuracy (k = 4 and k = 8 score alike), but a smaller one loses the scans whose model the
embedding ranks 5th to 8th.

The ``no-geo`` ablation stops after the embedding: top-1 at its best turn, fitted to the box,
with neither occupancy matching nor ICP (the rest of the top-k are its runner-ups).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from services.retrieval.alignment import extents_in_model_axes, unit_points_in_model_axes
from services.retrieval.index import CatalogIndex, similarities, top_k_of_scores
from services.retrieval.matching import (
    N_TURNS,
    Hypothesis,
    MatchingConfig,
    category_penalty,
    category_prior,
    rank_hypotheses,
    turn_mask,
)
from services.retrieval.model_bank import ModelBank
from services.retrieval.retriever import (
    RefinementConfig,
    Retrieval,
    ScanQuery,
    place_best,
    points_in_box,
    scan_grids,
    unit_scan_points,
)

if TYPE_CHECKING:
    from services.retrieval.networks import RetrievalNetwork


@dataclass
class LearnedConfig:
    """The learned retriever."""

    matching: MatchingConfig = field(default_factory=MatchingConfig)
    refinement: RefinementConfig = field(default_factory=RefinementConfig)
    top_k: int = 8
    """Candidates taken from the embedding into occupancy matching (module docstring)."""
    similarity_weight: float = 1.0
    """Weight of the embedding term (1 − cosine similarity at each turn) added to the ranking error."""
    prior_weight: float = 0.3
    """Weight of log(category prior) added to the cosine similarity before the top-k: how much the
    segmenter's category (fusion's votes) counts against shape alone. 0.3, not 0.05: with the
    learned masks shape overrode fusion's category for 7 of 27 objects, wrongly for 5 (training
    rooms 1,000,005 and 1,000,008: CA 0.643 / 0.650 at 0.05, 0.786 / 0.900 at 0.3, PA unchanged)."""
    scan_subsets: int = 4
    """Random point subsets encoded per scan and turn, averaged."""
    keep_observed: bool = True
    """Match against max(decoded, observed) occupancy: cells the scan saw stay occupied whatever the
    decoder says, the decoder fills in what it did not see."""
    geometric: bool = True
    """Occupancy matching and ICP after the top-k; False is the no-geo ablation (embedding top-1)."""
    seed: int = 0
    """Seed of the point subsets."""


@dataclass
class EmbeddingCandidates:
    """The embedding's top-k models of one query, best first."""

    models: np.ndarray
    """(k,) bank indices."""
    ranking: np.ndarray
    """(k,) best-turn cosine similarity plus the prior term (what the top-k ranked by)."""
    best_turn: np.ndarray
    """(k,) the turn of each model's best similarity."""
    similarity: np.ndarray
    """(k, 4) cosine similarity per turn, -inf where a turn is not a hypothesis."""


@dataclass
class EncodedScans:
    """Network outputs of Q queries under the 4 turns."""

    embeddings: np.ndarray
    """(Q, 4, D) unit scan embeddings."""
    occupancy: np.ndarray
    """(Q, 4, R³) decoded complete-occupancy probabilities."""


class LearnedRetriever:
    """Embedding top-k over the whole catalog, then geometry-aligned selection (Fig. 7)."""

    def __init__(self, bank: ModelBank, network: RetrievalNetwork, index: CatalogIndex,
                 config: LearnedConfig | None = None, device: str = "cpu"):
        if index.ids != bank.ids:
            raise ValueError("the embedding index and the model bank list different models")
        self.bank, self.network, self.index = bank, network.eval(), index
        self.config = config or LearnedConfig()
        self.device = device
        self.name = "learned" if self.config.geometric else "no-geo"
        refinement = self.config.refinement
        self._refinement = refinement if self.config.geometric else replace(
            refinement, turn_tie_margin=-1.0, icp=replace(refinement.icp, iterations=0))
        every_model = np.arange(len(bank.ids))
        self._allowed_turns = {known: turn_mask(bank, every_model, known) for known in (False, True)}

    def encode(self, queries: list[ScanQuery], in_box: list[np.ndarray]) -> EncodedScans:
        """Embeddings and decoded occupancies of each query under each turn."""
        import torch
        from torch.nn import functional

        network_config = self.network.config
        rng = np.random.default_rng(self.config.seed)
        subsets = self.config.scan_subsets
        points, log_extents = [], []
        for query, inside in zip(queries, in_box, strict=True):
            unit = unit_scan_points(inside, query.obb)
            for turn in range(N_TURNS):
                turned = unit_points_in_model_axes(unit, turn)
                chosen = rng.integers(len(turned), size=(subsets, network_config.points))
                points.append(turned[chosen])
                log_extents.append(np.repeat(np.log(extents_in_model_axes(query.obb.extents, turn))[None], subsets, 0))
        unit_points = torch.from_numpy(np.concatenate(points).astype(np.float32)).to(self.device)
        extents = torch.from_numpy(np.concatenate(log_extents).astype(np.float32)).to(self.device)
        shape = (len(queries), N_TURNS, subsets)
        with torch.no_grad():
            latent = self.network.encode_scans(unit_points, extents)
            embeddings = self.network.embed(latent).reshape(*shape, -1).mean(dim=2)
            occupancy = torch.sigmoid(self.network.decode(latent, unit_points)).reshape(*shape, -1).mean(dim=2)
        return EncodedScans(embeddings=functional.normalize(embeddings, dim=-1).cpu().numpy(),
                            occupancy=occupancy.cpu().numpy())

    def candidates(self, query: ScanQuery, embeddings: np.ndarray) -> EmbeddingCandidates:
        """The top-k models for a query's scan embeddings under the 4 turns (4, D)."""
        per_turn = similarities(embeddings, self.index.embeddings)
        allowed = self._allowed_turns[bool(query.obb.front_known)].T
        per_turn = np.where(allowed, per_turn, -np.inf)
        best_turn = np.argmax(per_turn, axis=0)
        similarity = per_turn[best_turn, np.arange(per_turn.shape[1])]
        prior = category_prior(query.category_scores)
        ranking = similarity - self.config.prior_weight * category_penalty(self.bank, prior, self.config.matching)
        chosen, values = top_k_of_scores(ranking[None], self.config.top_k)
        return EmbeddingCandidates(models=chosen[0], ranking=values[0], best_turn=best_turn[chosen[0]],
                                   similarity=per_turn[:, chosen[0]].T)

    def retrieve(self, queries: list[ScanQuery]) -> list[Retrieval]:
        """One retrieval per query, in order (ValueError for a query that cannot be answered)."""
        if not queries:
            return []
        in_box = [points_in_box(query, self.config.refinement.box_margin) for query in queries]
        encoded = self.encode(queries, in_box)
        results = []
        for row, (query, inside) in enumerate(zip(queries, in_box, strict=True)):
            candidates = self.candidates(query, encoded.embeddings[row])
            if self.config.geometric:
                prior = category_prior(query.category_scores)
                occupancy = encoded.occupancy[row]
                if self.config.keep_observed:
                    observed = scan_grids(unit_scan_points(inside, query.obb), self.config.matching.occupancy.resolution)
                    occupancy = np.maximum(occupancy, observed)
                embedding_error = self.config.similarity_weight * (1 - np.maximum(candidates.similarity, -1.0))
                hypotheses = rank_hypotheses(self.bank, candidates.models, occupancy, query.obb.extents,
                                             query.obb.front_known, category_penalty(self.bank, prior, self.config.matching),
                                             self.config.matching, extra_error=embedding_error)
            else:
                hypotheses = [Hypothesis(model=int(m), turn=int(t), error=float(1 - s), occupancy_error=float("nan"))
                              for m, t, s in zip(candidates.models, candidates.best_turn, candidates.ranking, strict=True)]
            results.append(place_best(self.bank, hypotheses, query, inside, self._refinement))
        return results
