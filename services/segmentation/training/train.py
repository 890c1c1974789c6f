"""Training the segmentation network on rendered frames (``recompose train segmentation``).

From scratch (no pretrained weights), seeded, resumable (:class:`services.perception.training_run.ResumableRun`:
an atomic checkpoint every few minutes with the network, the optimiser, the batch stream's state
and the elapsed time) and budgeted. Frames are from train-split rooms and models; the held-out
figures (:mod:`services.segmentation.training.evaluate`) are measured on frames of test-split
rooms and models every ``eval_every`` steps. Shards that a still-running dataset build completes
are taken in at each checkpoint. The run ends with the weights file
(:func:`services.segmentation.learned.save_weights`) and the model card in the run directory.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.paths import datasets_dir, train_dir
from common.training_runs import CHECKPOINT_FILE, TrainingReporter
from services.perception.training_run import OptimiserConfig, ResumableRun, clipped_step, warmup_cosine_rate
from services.segmentation.grouping import GroupingConfig, group_batch
from services.segmentation.instances import Instances
from services.segmentation.learned import SHIPPED_WEIGHTS, NetworkHeads, save_weights
from services.segmentation.net import SegmentationNet, SegmentationNetConfig, network_input
from services.segmentation.training.data import Frames, TargetConfig, batch, load_frames
from services.segmentation.training.evaluate import evaluate_segmenter
from services.segmentation.training.losses import SegmentationLossConfig, segmentation_loss


@dataclass
class SegmentationTrainConfig:
    """One training run of the segmentation network."""

    data_dir: Path = field(default_factory=lambda: datasets_dir() / "segmentation_train")
    """Segmentation dataset of train-split frames (``recompose dataset build segmentation``)."""
    held_out_dir: Path = field(default_factory=lambda: datasets_dir() / "segmentation_test")
    """Segmentation dataset of test-split frames for the held-out figures."""
    run_dir: Path = field(default_factory=lambda: train_dir("segmentation") / "default")
    """Run directory: the checkpoint, then the weights and the model card."""
    steps: int = 8000
    """Optimiser steps."""
    batch_size: int = 8
    """Frames per step."""
    optimiser: OptimiserConfig = field(default_factory=lambda: OptimiserConfig(learning_rate=2e-3, warmup_steps=200))
    """AdamW, its schedule and the gradient clip."""
    seed: int = 0
    """Seed of the initialisation, the batches and the augmentation."""
    budget_s: float = 4 * 3600.0
    """Training time budget (resumed runs count their earlier time), seconds."""
    checkpoint_every_s: float = 180.0
    """Seconds between checkpoints."""
    eval_every: int = 400
    """Steps between held-out evaluations."""
    eval_frames: int = 128
    """Held-out frames of each evaluation during training (the final one uses them all)."""
    threads: int = 2
    """torch CPU threads."""
    net: SegmentationNetConfig = field(default_factory=SegmentationNetConfig)
    """The network."""
    targets: TargetConfig = field(default_factory=TargetConfig)
    """Targets and augmentation."""
    loss: SegmentationLossConfig = field(default_factory=SegmentationLossConfig)
    """The loss terms' weights."""
    grouping: GroupingConfig = field(default_factory=GroupingConfig)
    """How the heads become instances (evaluation and the shipped weights)."""

    @property
    def weights(self) -> Path:
        """The weights file the run writes, under the name the package ships it."""
        return self.run_dir / SHIPPED_WEIGHTS.name


class TrainingRun(ResumableRun):
    """A segmentation run's state: the shared run state and the batch stream's generator."""

    def __init__(self, config: SegmentationTrainConfig):
        torch.manual_seed(config.seed)
        super().__init__(SegmentationNet(config.net), config.optimiser, config.run_dir / CHECKPOINT_FILE,
                         network_key="model", identity={"net": asdict(config.net), "loss": asdict(config.loss)})
        self.rng = np.random.default_rng(config.seed)

    def extra_state(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]


def evaluate_network(network: SegmentationNet, frames: Frames, grouping: GroupingConfig,
                     batch_size: int = 32) -> dict[str, float]:
    """Held-out figures of the network (eval mode for the measurement, then back to training mode)."""
    was_training = network.training
    network.eval()
    heads = NetworkHeads(network, "cpu")
    cache: dict[int, Any] = {}

    def segment(index: int) -> Instances:
        if index not in cache:
            cache.clear()
            indices = range(index, min(index + batch_size, len(frames)))
            inputs = np.stack([network_input(frames.color[i], frames.depth_m[i]) for i in indices])
            cache.update(zip(indices, group_batch(*heads(inputs), grouping), strict=True))
        return cache[index]

    try:
        return evaluate_segmenter(frames, segment)
    finally:
        network.train(was_training)


def train_segmentation(config: SegmentationTrainConfig, resume: bool = True,
                       report: TrainingReporter | None = None) -> dict[str, Any]:
    """Train, resuming from the run directory's checkpoint when ``resume`` and there is one, then
    write the weights and the model card there; returns the training record."""
    from services.segmentation.training.model_card import write_model_card
    from sim.datasets.shards import completed_shards, read_manifest

    torch.set_num_threads(config.threads)
    train = load_frames(config.data_dir)
    shards_loaded = len(completed_shards(config.data_dir))
    held_out = load_frames(config.held_out_dir)
    during = held_out.subset(np.random.default_rng(config.seed + 1).permutation(len(held_out))[:config.eval_frames])
    run = TrainingRun(config)
    resumed = resume and run.resume()
    run.network.train()

    def take_step() -> dict[str, float]:
        tensors = batch(train, run.rng.integers(len(train), size=config.batch_size), config.targets, run.rng)
        terms = segmentation_loss(run.network(tensors[0]), *tensors[1:], config.loss)
        clipped_step(run.optimiser, terms.total, run.network.parameters(), config.optimiser.grad_clip)
        return {"loss": terms.total.item(), "semantic": terms.semantic.item(), "centre": terms.centre.item(),
                "offset": terms.offset.item()}

    def take_in_new_shards() -> None:
        nonlocal train, shards_loaded
        if len(completed_shards(config.data_dir)) > shards_loaded:
            train = load_frames(config.data_dir)
            shards_loaded = len(completed_shards(config.data_dir))

    def rate(step: int, elapsed_s: float) -> float:
        return warmup_cosine_rate(step, config.steps, config.optimiser, least_progress=elapsed_s / config.budget_s)

    def figures() -> dict[str, float]:
        measured = evaluate_network(run.network, during, config.grouping)
        return {key: measured[key] for key in ("ap50", "ap50_agnostic", "miou")}

    run.train(config, rate, take_step, figures, report, take_in_new_shards)
    run.save_checkpoint()
    final = evaluate_network(run.network, held_out, config.grouping)
    manifest = read_manifest(config.data_dir)
    record = {
        "data": str(config.data_dir), "train_frames": len(train), "held_out": str(config.held_out_dir),
        "held_out_frames": len(held_out), "steps": run.step, "batch_size": config.batch_size,
        "train_time_s": round(run.elapsed_s, 1), "threads": config.threads, "seed": config.seed, "resumed": resumed,
        "parameters": sum(p.numel() for p in run.network.parameters()), "held_out_metrics": final,
        "input_size": [config.net.width, config.net.height],
        "dataset_parameters": {k: manifest["parameters"][k] for k in ("seed", "split", "catalog_hash")},
        "held_out_parameters": {k: read_manifest(config.held_out_dir)["parameters"][k]
                                for k in ("seed", "split", "catalog_hash")},
        "history": run.history, "torch": str(torch.__version__),
    }
    save_weights(config.weights, run.network, config.grouping, str(manifest["parameters"]["catalog_hash"]), record)
    write_model_card(config.run_dir)
    return record
