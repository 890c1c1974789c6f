"""Training the retrieval networks (paper §4.4, Fig. 7): ``recompose train retrieval``.

Scan encoder, CAD encoder and occupancy decoder train jointly on pose-dataset scans of
train-split catalog models (test-split models are never scanned for training):

- InfoNCE: each scan's embedding against the CAD embeddings of every train-split model (fresh
  surface samples each step), temperature ``temperature``, so it lands next to its own model's;
- binary cross-entropy of the decoded occupancy against the complete model's occupancy in the
  same (perturbed) box, weighted by ``occupancy_weight``;
- a turn contrast, weighted by ``turn_weight``: the same scan under a wrong yaw hypothesis must
  lie farther from its model than under the right one (inference compares the four turns).

Adam with a warm-up and cosine decay, seeded; a checkpoint every ``checkpoint_every`` steps in
the run directory holds the networks, the optimiser, the step and the random state, so a stopped
run resumes where it stopped and ends with the same weights (a run may also resume with more
steps). Held-out figures — top-1 category and model of the embedding over the whole catalog, IoU
of the decoded occupancy — are computed on scans from rooms kept out of training, and, when
given, on scans of test-split models. :func:`export` writes the weights and their model card.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional

from common.training_runs import CHECKPOINT_FILE, CheckpointMismatch, TrainingReporter
from services.retrieval.model_bank import ModelBank
from services.retrieval.networks import NetworkConfig, RetrievalNetwork
from services.retrieval.training_data import (
    SYMMETRY_TURNS,
    AugmentConfig,
    Batch,
    ScanSet,
    make_batch,
    turned_inputs,
    wrong_turns,
)
from services.retrieval.weights import save_weights

CARD_FILE = "MODEL_CARD.md"


@dataclass
class TrainConfig:
    """Joint training of the retrieval networks."""

    network: NetworkConfig = field(default_factory=NetworkConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    steps: int = 2500
    """Optimiser steps."""
    batch_size: int = 48
    """Scans per step."""
    contrast_models: int = 64
    """Train-split models whose CAD embeddings each step's InfoNCE contrasts against: the batch's
    own models plus random others (all of them when there are fewer)."""
    learning_rate: float = 1e-3
    """Peak Adam learning rate."""
    warmup_steps: int = 100
    """Steps of linear learning-rate warm-up before the cosine decay."""
    weight_decay: float = 1e-5
    """Adam L2 weight decay."""
    temperature: float = 0.07
    """InfoNCE softmax temperature."""
    occupancy_weight: float = 5.0
    """Weight of the occupancy BCE against InfoNCE."""
    turn_weight: float = 0.5
    """Weight of the turn contrast: each scan's true model must be closer to the scan seen under its
    right yaw hypothesis than under a wrong one (2-way InfoNCE), so per-turn similarities rank turns."""
    validation_fraction: float = 0.1
    """Share of the training rooms whose scans are held out for the progress figures."""
    eval_every: int = 250
    """Steps between held-out evaluations."""
    checkpoint_every: int = 250
    """Steps between checkpoints."""
    max_points_loaded: int = 1024
    """Points kept per scan in memory (a random subset of the shard's)."""
    seed: int = 0
    """Seed of initialisation, batches and augmentation."""

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "network": self.network.to_json()}


def info_nce(scan_embeddings: torch.Tensor, model_embeddings: torch.Tensor, targets: torch.Tensor,
             temperature: float) -> torch.Tensor:
    """Mean InfoNCE of scans (B, D) against models (M, D), unit vectors, true model index (B,)."""
    return functional.cross_entropy(scan_embeddings @ model_embeddings.T / temperature, targets)


def turn_contrast(network: RetrievalNetwork, batch: Batch, scan_embeddings: torch.Tensor, true_models: torch.Tensor,
                  bank: ModelBank, generator: torch.Generator, temperature: float) -> torch.Tensor:
    """Mean 2-way InfoNCE of each scan's right-turn vs a wrong-turn embedding against its true
    model's embedding (B, D); scans of models every turn maps onto themselves are left out."""
    turns = wrong_turns(batch.model.numpy(), bank, generator)
    asymmetric = turns > 0
    if not asymmetric.any():
        return torch.zeros(())
    points, log_extents = turned_inputs(batch.unit_points[asymmetric], batch.log_extents[asymmetric], turns[asymmetric])
    wrong = network.embed(network.encode_scans(points, log_extents))
    truth = true_models[asymmetric]
    logits = torch.stack([(scan_embeddings[asymmetric] * truth).sum(1), (wrong * truth).sum(1)], dim=1) / temperature
    return functional.cross_entropy(logits, torch.zeros(len(logits), dtype=torch.long))


def occupancy_iou(probabilities: torch.Tensor, target: torch.Tensor, threshold: float = 0.5) -> float:
    """Mean IoU of thresholded occupancies (B, C) against binary targets (B, C)."""
    predicted, actual = probabilities >= threshold, target >= 0.5
    union = (predicted | actual).sum(dim=1).clamp(min=1)
    return float(((predicted & actual).sum(dim=1) / union).mean())


def model_inputs(bank: ModelBank, models: np.ndarray, n_points: int, generator: torch.Generator
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """CAD-encoder inputs of bank models (K,): random surface samples (K, n, 3) / extents, log extents (K, 3)."""
    unit = torch.from_numpy(bank.surface_points[models] / bank.extents[models][:, None, :].astype(np.float32))
    chosen = torch.randint(unit.shape[1], (len(models), n_points), generator=generator)
    return (torch.gather(unit, 1, chosen[..., None].expand(-1, -1, 3)),
            torch.log(torch.from_numpy(bank.extents[models]).float()))


@torch.no_grad()
def evaluate(network: RetrievalNetwork, scans: ScanSet, bank: ModelBank, seed: int = 0,
             batch_size: int = 256) -> dict[str, float]:
    """Held-out figures on ``scans`` in their GT boxes: embedding top-1 over every bank model
    (model and category), the share of scans of asymmetric models whose right turn is closer to
    their model than every wrong turn, and the decoded occupancy's IoU."""
    network.eval()
    generator = torch.Generator().manual_seed(seed)
    models = np.arange(len(bank.ids))
    catalog_embeddings = torch.cat([network.encode_models(*model_inputs(bank, models[i:i + batch_size],
                                                                        network.config.points, generator))
                                    for i in range(0, len(models), batch_size)])
    hits_model = hits_category = hits_turn = asymmetric = 0
    ious = []
    wrong = {symmetry: [t for t in range(1, 4) if t not in SYMMETRY_TURNS[symmetry]] for symmetry in SYMMETRY_TURNS}
    categories = np.array(bank.categories)
    for start in range(0, len(scans), batch_size):
        rows = np.arange(start, min(start + batch_size, len(scans)))
        batch = make_batch(scans, rows, bank, network.config.points, network.config.resolution, generator, None)
        latent = network.encode_scans(batch.unit_points, batch.log_extents)
        scan_embeddings = network.embed(latent)
        best = (scan_embeddings @ catalog_embeddings.T).argmax(dim=1).numpy()
        truth = batch.model.numpy()
        true_models = catalog_embeddings[batch.model]
        right = (scan_embeddings * true_models).sum(1)
        beaten = torch.zeros(len(rows), dtype=torch.bool)
        for turn in range(1, 4):
            wrong_here = torch.tensor([turn in wrong[bank.symmetries[m]] for m in truth])
            turned = network.embed(network.encode_scans(*turned_inputs(batch.unit_points, batch.log_extents,
                                                                       torch.full((len(rows),), turn))))
            beaten |= wrong_here & ((turned * true_models).sum(1) >= right)
        has_wrong = torch.tensor([bool(wrong[bank.symmetries[m]]) for m in truth])
        asymmetric += int(has_wrong.sum())
        hits_turn += int((has_wrong & ~beaten).sum())
        hits_model += int(np.sum(best == truth))
        hits_category += int(np.sum(categories[best] == categories[truth]))
        probabilities = torch.sigmoid(network.decode(latent, batch.unit_points))
        ious.append(occupancy_iou(probabilities, batch.target_occupancy) * len(rows))
    count = max(len(scans), 1)
    return {"top1_model": hits_model / count, "top1_category": hits_category / count,
            "turn": hits_turn / max(asymmetric, 1), "occupancy_iou": float(np.sum(ious)) / count,
            "scans": len(scans)}


def contrast_set(batch_models: np.ndarray, train_models: np.ndarray, size: int, generator: torch.Generator
                 ) -> tuple[np.ndarray, torch.Tensor]:
    """Models (K,) to contrast a batch against — its own models, then random other train models
    up to ``size`` — and each scan's target position (B,) among them."""
    own = np.unique(batch_models)
    others = np.setdiff1d(train_models, own)
    extra = others[torch.randperm(len(others), generator=generator).numpy()[:max(0, size - len(own))]]
    contrasted = np.concatenate([own, extra])
    return contrasted, torch.from_numpy(np.searchsorted(own, batch_models))


def split_by_room(scans: ScanSet, fraction: float, seed: int) -> tuple[ScanSet, ScanSet]:
    """(training, held-out) scans, the held-out ones from a seeded ``fraction`` of the rooms."""
    rooms = np.unique(scans.room_seed)
    held_rooms = np.random.default_rng(seed).permutation(rooms)[:max(1, round(fraction * len(rooms)))]
    held = np.isin(scans.room_seed, held_rooms)
    return scans.subset(np.flatnonzero(~held)), scans.subset(np.flatnonzero(held))


def _resumed_settings(config_json: dict[str, Any]) -> dict[str, Any]:
    """What a checkpoint's config must share with a run to resume it: everything but the step count."""
    return {name: value for name, value in config_json.items() if name != "steps"}


def _learning_rate(step: int, config: TrainConfig) -> float:
    if step < config.warmup_steps:
        return config.learning_rate * (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
    return config.learning_rate * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))


@dataclass
class TrainResult:
    """What a training run produced."""

    network: RetrievalNetwork
    steps: int
    train_s: float
    """Wall time of this run's steps (a resumed run adds the earlier runs' time)."""
    held_out: dict[str, float]
    """Figures on scans of held-out training rooms."""
    test_split: dict[str, float] | None
    """Figures on scans of test-split models, when such scans were given."""
    final_loss: float
    threads: int
    """torch CPU threads of the last run."""


def train(scans: ScanSet, bank: ModelBank, config: TrainConfig, run_dir: Path, test_scans: ScanSet | None = None,
          threads: int = 2, resume: bool = True, report: TrainingReporter | None = None) -> TrainResult:
    """Train the retrieval networks on ``scans``, resuming from the checkpoint in ``run_dir`` when
    ``resume`` and there is one, with ``threads`` torch CPU threads (a run may resume with another
    count: results do not depend on it)."""
    report = report or TrainingReporter()
    torch.set_num_threads(threads)
    train_models = np.flatnonzero(np.array(bank.splits) == "train")
    if not np.isin(scans.model, train_models).all():
        raise ValueError("training scans include test-split models; train on train-split scans only")
    training_scans, held_out = split_by_room(scans, config.validation_fraction, config.seed)
    torch.manual_seed(config.seed)
    network = RetrievalNetwork(config.network)
    optimiser = torch.optim.Adam(network.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    generator = torch.Generator().manual_seed(config.seed)
    state = {"step": 0, "train_s": 0.0, "loss": float("nan"), "figures": {}}
    checkpoint = Path(run_dir) / CHECKPOINT_FILE
    if resume and checkpoint.is_file():
        saved = torch.load(checkpoint, weights_only=False)
        if (_resumed_settings(saved["config"]) != _resumed_settings(config.to_json())
                or saved["catalog_hash"] != bank.catalog_hash):
            raise CheckpointMismatch(f"{checkpoint} holds a run of another config or catalog; "
                                     "start over (--fresh) or train in another run directory")
        network.load_state_dict(saved["network"])
        optimiser.load_state_dict(saved["optimiser"])
        generator.set_state(saved["generator"])
        state = saved["state"]
    while state["step"] < config.steps:
        started = time.perf_counter()
        network.train()
        for group in optimiser.param_groups:
            group["lr"] = _learning_rate(state["step"], config)
        rows = torch.randint(len(training_scans), (config.batch_size,), generator=generator).numpy()
        batch = make_batch(training_scans, rows, bank, config.network.points, config.network.resolution,
                           generator, config.augment)
        latent = network.encode_scans(batch.unit_points, batch.log_extents)
        contrasted, targets = contrast_set(batch.model.numpy(), train_models, config.contrast_models, generator)
        model_embeddings = network.encode_models(*model_inputs(bank, contrasted, config.network.points, generator))
        scan_embeddings = network.embed(latent)
        contrastive = info_nce(scan_embeddings, model_embeddings, targets, config.temperature)
        turn = turn_contrast(network, batch, scan_embeddings, model_embeddings[targets], bank, generator,
                             config.temperature)
        occupancy = functional.binary_cross_entropy_with_logits(network.decode(latent, batch.unit_points),
                                                                batch.target_occupancy)
        loss = contrastive + config.occupancy_weight * occupancy + config.turn_weight * turn
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        state["step"] += 1
        state["train_s"] += time.perf_counter() - started
        state["loss"] = float(loss.detach())
        evaluated = state["step"] % config.eval_every == 0 or state["step"] == config.steps
        if evaluated:
            state["figures"] = evaluate(network, held_out, bank, seed=config.seed)
        if state["step"] % config.checkpoint_every == 0 or state["step"] == config.steps:
            _save_checkpoint(checkpoint, network, optimiser, generator, state, config, bank.catalog_hash)
        figures = {"loss": state["loss"], **{f"held_out_{name}": value for name, value in state["figures"].items()}}
        if evaluated:
            report.evaluation(state["step"], config.steps, figures)
        report.step(state["step"], config.steps, figures)
    test_figures = evaluate(network, test_scans, bank, seed=config.seed) if test_scans is not None else None
    network.eval()
    return TrainResult(network=network, steps=state["step"], train_s=state["train_s"], held_out=state["figures"],
                       test_split=test_figures, final_loss=state["loss"], threads=threads)


def _save_checkpoint(path: Path, network: RetrievalNetwork, optimiser: torch.optim.Optimizer,
                     generator: torch.Generator, state: dict[str, Any], config: TrainConfig, catalog_hash: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    torch.save({"network": network.state_dict(), "optimiser": optimiser.state_dict(),
                "generator": generator.get_state(), "state": state, "config": config.to_json(),
                "catalog_hash": catalog_hash}, partial)
    partial.replace(path)


def export(result: TrainResult, config: TrainConfig, bank: ModelBank, weights_path: Path,
           data: dict[str, Any]) -> dict[str, Any]:
    """Write the weights and their model card (MODEL_CARD.md beside them); returns the metadata."""
    parameters = sum(p.numel() for p in result.network.parameters())
    metadata = {"catalog_hash": bank.catalog_hash, "steps": result.steps, "train_s": round(result.train_s, 1),
                "threads": result.threads,
                "parameters": parameters, "final_loss": result.final_loss, "held_out": result.held_out,
                "test_split": result.test_split, "data": data, "config": config.to_json()}
    save_weights(weights_path, result.network, metadata)
    (Path(weights_path).parent / CARD_FILE).write_text(model_card(metadata, Path(weights_path)))
    return metadata


def figures_text(values: dict[str, float] | None) -> str:
    """``top1_model 0.812, ..., scans 240``: held-out figures as text (``not measured`` when there are none)."""
    if not values:
        return "not measured"
    return ", ".join(f"{name} {value:.3f}" if isinstance(value, float) else f"{name} {value}"
                     for name, value in values.items())


def model_card(metadata: dict[str, Any], weights_path: Path) -> str:
    """The model card text of exported weights."""
    from services.retrieval.weights import weights_hash

    config = metadata["config"]
    return f"""# Retrieval networks (paper §4.4, Fig. 7)

Scan encoder, CAD encoder (PointNet, {config['network']['points']} points, widths
{config['network']['point_widths']}, {config['network']['latent_dim']}-d embedding) and occupancy
decoder ({config['network']['resolution']}³ cells), trained jointly with InfoNCE (temperature
{config['temperature']}) + {config['occupancy_weight']} × occupancy BCE by `recompose train retrieval`.

- File: `{weights_path.name}`, {weights_path.stat().st_size / 2**20:.1f} MiB, hash `{weights_hash(weights_path)}`,
  {metadata['parameters']:,} parameters.
- Catalog: hash `{metadata['catalog_hash']}` (the index is rebuilt for any other catalog; the CAD
  encoder embeds its models, but the figures below hold for this one).
- Data: {json.dumps(metadata['data'])}. Training scans are of train-split models only.
- Training: {metadata['steps']} steps of {config['batch_size']} scans, seed {config['seed']},
  {metadata['train_s'] / 60:.1f} min with {metadata['threads']} torch CPU thread(s); final loss {metadata['final_loss']:.3f}.
- Held-out rooms (scans of train-split models from rooms never trained on, GT boxes):
  {figures_text(metadata['held_out'])}.
- Test-split models (scans of models never trained on, GT boxes): {figures_text(metadata['test_split'])}.

Top-1 figures are of the embedding alone over every catalog model; the full pipeline (top-k,
decoded-occupancy matching, ICP) is measured by `recompose bench retrieval`.
"""
