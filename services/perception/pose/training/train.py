"""Training the pose network on simulated scans (paper §4.2, Eq. 1; ``recompose train pose``).

Seeded (the model initialisation and the batch stream), resumable (an atomic checkpoint every
few minutes holds the model, the optimiser, the batch stream's state and the elapsed time) and
budgeted: it stops at ``steps`` or when the time budget is spent, whichever comes first, and
writes into its run directory the weights file with its training record
(``pose.infer.save_weights``) and the model card. Held-out figures (OBB IoU, rotation error
modulo symmetry) are measured every ``eval_every`` steps on scans of test-split variants when a
held-out dataset is given, else on the last shard's worth of training samples kept out of
training. With a held-out dataset, shards that a still-running dataset build completes are taken
in at each checkpoint (the shard format allows reading a dataset while it grows).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.paths import datasets_dir, train_dir
from common.training_runs import CHECKPOINT_FILE, TrainingReporter
from services.perception.pose.infer import PLAIN_CHAMFER_WEIGHTS, SHIPPED_POSE_WEIGHTS, save_weights
from services.perception.pose.input import PoseInputConfig
from services.perception.pose.net import PoseNet, PoseNetConfig, parameter_count
from services.perception.pose.training.data import PreparedPoses, augment, batch_tensors, load_prepared
from services.perception.pose.training.evaluate import evaluate_model
from services.perception.pose.training.losses import PoseLossConfig, pose_loss
from services.perception.pose.training.model_card import write_model_card
from services.perception.training_run import OptimiserConfig, ResumableRun, clipped_step, warmup_cosine_rate


@dataclass
class PoseTrainConfig:
    """One training run of the pose network (``recompose train pose``)."""

    data_dir: Path = field(default_factory=lambda: datasets_dir() / "pose_train")
    """Pose dataset of train-split scans (``recompose dataset build pose``)."""
    held_out_dir: Path | None = field(default_factory=lambda: datasets_dir() / "pose_test")
    """Pose dataset of test-split scans for the held-out figures (None or missing: hold out train samples)."""
    run_dir: Path = field(default_factory=lambda: train_dir("pose") / "default")
    """Run directory: the checkpoint, then the weights (:attr:`weights`) and the model card."""
    cache_dir: Path = field(default_factory=lambda: train_dir("pose_prepared"))
    """Prepared (normalised, FPS-sampled) shards, shared by runs with the same input config."""
    steps: int = 2000
    """Optimiser steps."""
    batch_size: int = 16
    """Samples per step."""
    optimiser: OptimiserConfig = field(default_factory=OptimiserConfig)
    """AdamW, its learning-rate schedule and the gradient clip."""
    seed: int = 0
    """Seed of the initialisation and of the batch stream."""
    budget_s: float = 3600.0
    """Training time budget (resumed runs count their earlier time), seconds."""
    checkpoint_every_s: float = 180.0
    """Seconds between checkpoints."""
    eval_every: int = 150
    """Steps between held-out evaluations."""
    eval_samples: int = 512
    """Held-out samples evaluated."""
    threads: int = 2
    """torch CPU threads."""
    net: PoseNetConfig = field(default_factory=PoseNetConfig)
    """The network."""
    loss: PoseLossConfig = field(default_factory=PoseLossConfig)
    """Eq. 1 (``loss.pose_weighted_chamfer=False`` is the no-pose-weight ablation)."""
    input: PoseInputConfig = field(default_factory=PoseInputConfig)
    """How clouds become network inputs."""

    @property
    def variant(self) -> str:
        """``pose`` (Eq. 2 weighted chamfer) or ``pose_plain_chamfer`` (the no-pose-weight ablation)."""
        return (SHIPPED_POSE_WEIGHTS if self.loss.pose_weighted_chamfer else PLAIN_CHAMFER_WEIGHTS).stem

    @property
    def weights(self) -> Path:
        """The weights file the run writes: ``run_dir/<variant>.pt``, the name the package ships it under."""
        return self.run_dir / f"{self.variant}.pt"


def learning_rate_at(step: int, elapsed_s: float, config: PoseTrainConfig) -> float:
    """Warm-up, then cosine decay over the run's progress: its share of the steps or of the budget.

    Taking whichever share is larger anneals the rate by the end of the budget also on a machine
    busier than expected (at the price of step-exact reproducibility when the budget binds).
    """
    return warmup_cosine_rate(step, config.steps, config.optimiser, least_progress=elapsed_s / config.budget_s)


def split_samples(train: PreparedPoses, held_out: PreparedPoses | None, config: PoseTrainConfig,
                  rng: np.random.Generator) -> tuple[PreparedPoses, PreparedPoses]:
    """(training samples, held-out samples): the held-out set, else a slice kept out of training."""
    if held_out is not None:
        return train, held_out.subset(rng.permutation(len(held_out))[:config.eval_samples])
    held = min(config.eval_samples, len(train) // 10)
    if held < 1:
        raise ValueError(f"expected at least 10 training samples to hold some out, got {len(train)}")
    return train.subset(np.arange(len(train) - held)), train.subset(np.arange(len(train) - held, len(train)))


def train_step(model: PoseNet, optimiser: torch.optim.Optimizer, batch: PreparedPoses,
               config: PoseTrainConfig) -> dict[str, float]:
    """One optimiser step of Eq. 1 on an (augmented) batch; the loss terms and the canonical AABB IoU."""
    points, floor, targets = batch_tensors(batch)
    terms = pose_loss(model(points, floor, complete=True), targets, config.loss)
    clipped_step(optimiser, terms.total, model.parameters(), config.optimiser.grad_clip)
    return {"loss": terms.total.item(), "rotation": terms.rotation.item(), "box": terms.box.item(),
            "completion": terms.completion.item(), "quadrant": terms.quadrant.item(), "iou": terms.iou.mean().item()}


class TrainingRun(ResumableRun):
    """A pose training run's state: the shared run state and the batch stream's generator."""

    def __init__(self, config: PoseTrainConfig):
        torch.manual_seed(config.seed)
        super().__init__(PoseNet(config.net), config.optimiser, config.run_dir / CHECKPOINT_FILE, network_key="model",
                         identity={"net": asdict(config.net),
                                   "pose_weighted_chamfer": config.loss.pose_weighted_chamfer})
        self.rng = np.random.default_rng(config.seed)

    def extra_state(self) -> dict[str, Any]:
        """The batch stream's generator state."""
        return {"rng": self.rng.bit_generator.state}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]


def train_pose(config: PoseTrainConfig, resume: bool = True, report: TrainingReporter | None = None,
               on_data: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Train, resuming from the run directory's checkpoint when ``resume`` and there is one, then
    write the weights and the model card there; returns the training record.

    ``on_data(done, total)`` reports shard preparation.
    """
    from sim.datasets.shards import completed_shards, read_manifest

    torch.set_num_threads(config.threads)
    shards_loaded = len(completed_shards(config.data_dir))
    train = load_prepared(config.data_dir, config.input, config.cache_dir, on_data)
    has_held_out = config.held_out_dir is not None and (config.held_out_dir / "manifest.json").is_file()
    held_out_set = load_prepared(config.held_out_dir, config.input, config.cache_dir, on_data) if has_held_out else None
    run = TrainingRun(config)
    resumed = resume and run.resume()
    train, held_out = split_samples(train, held_out_set, config, np.random.default_rng(config.seed + 1))
    samples_at_start = len(train)

    def take_step() -> dict[str, float]:
        batch = augment(train.subset(run.rng.integers(len(train), size=config.batch_size)), run.rng,
                        config.input.align_to_footprint)
        return train_step(run.network, run.optimiser, batch, config)

    def take_in_new_shards() -> None:
        nonlocal train, shards_loaded
        if has_held_out and len(completed_shards(config.data_dir)) > shards_loaded:
            train = load_prepared(config.data_dir, config.input, config.cache_dir)
            shards_loaded = len(completed_shards(config.data_dir))

    run.train(config, lambda step, elapsed_s: learning_rate_at(step, elapsed_s, config), take_step,
              lambda: evaluate_model(run.network, held_out), report, take_in_new_shards)
    final = evaluate_model(run.network, held_out)
    run.save_checkpoint()
    manifest = read_manifest(config.data_dir)
    record = {
        "data": str(config.data_dir), "train_samples": len(train), "train_samples_at_start": samples_at_start,
        "held_out": str(config.held_out_dir) if has_held_out else "last training samples",
        "held_out_samples": len(held_out),
        "steps": run.step, "batch_size": config.batch_size, "train_time_s": round(run.elapsed_s, 1),
        "threads": config.threads, "seed": config.seed, "resumed": resumed,
        "parameters": parameter_count(run.network), "held_out_metrics": final,
        "pose_weighted_chamfer": config.loss.pose_weighted_chamfer,
        "dataset_parameters": {k: manifest["parameters"][k] for k in ("seed", "split", "catalog_hash")},
        "history": run.history, "torch": str(torch.__version__),
    }
    save_weights(config.weights, run.network, config.input, str(manifest["parameters"]["catalog_hash"]), record)
    write_model_card(config.run_dir)
    return record
