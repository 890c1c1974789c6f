"""Training the RGCN on noisy scene graphs (paper §4.3, Eq. 4 + corner term; ``recompose train rgcn``).

Seeded (initialisation, sample bank and batch stream), resumable (an atomic checkpoint every few
minutes and at the end holds the network, the optimiser, the step, the elapsed time and the
history) and budgeted (``steps`` or ``budget_s``, whichever comes first). Samples come from a
*bank*: ``variants_per_room`` fresh noisy, turned samples of every training room
(:mod:`services.perception.rgcn.training.data`), of which ``refresh_per_step`` random ones are redrawn
after every step, so the network keeps seeing new noise at a fraction of the cost of drawing
every batch afresh (a resumed run redraws its bank from the seed and the step: the same
distribution, not the same samples). Held-out figures (PA, overlap, floating of
:mod:`services.perception.rgcn.training.evaluate`) are measured every ``eval_every`` steps on test-split rooms
with the dataset's stored noisy boxes; at the end the same rooms are refined by the classical
optimisation too, and the weights file and model card, written into the run directory, record both.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.catalog import CATEGORIES
from common.paths import datasets_dir, train_dir
from common.training_runs import CHECKPOINT_FILE, TrainingReporter
from services.perception.rgcn.infer import SHIPPED_RGCN_WEIGHTS, save_rgcn
from services.perception.rgcn.net import RGCN, RGCNConfig, parameter_count
from services.perception.rgcn.scene_graph import collate
from services.perception.rgcn.training.data import (
    RoomSample,
    SampleConfig,
    SceneRecord,
    held_out_sample,
    load_scene_records,
    training_sample,
)
from services.perception.rgcn.training.evaluate import RoomBoxes, RoomTruth, refinement_figures
from services.perception.rgcn.training.losses import SceneLossConfig, scene_loss
from services.perception.training_run import OptimiserConfig, ResumableRun, clipped_step, warmup_cosine_rate


@dataclass
class RGCNTrainConfig:
    """One training run of the RGCN (``recompose train rgcn``)."""

    data_dir: Path = field(default_factory=lambda: datasets_dir() / "scene_train")
    """Scene-graph dataset of train-split rooms (``recompose dataset build scene``)."""
    held_out_dir: Path = field(default_factory=lambda: datasets_dir() / "scene_test")
    """Scene-graph dataset of test-split rooms for the held-out figures."""
    run_dir: Path = field(default_factory=lambda: train_dir("rgcn") / "default")
    """Run directory: the checkpoint, then the weights (:attr:`weights`) and the model card."""
    steps: int = 1500
    """Optimiser steps."""
    batch_size: int = 16
    """Rooms per step."""
    optimiser: OptimiserConfig = field(default_factory=OptimiserConfig)
    """AdamW, its learning-rate schedule and the gradient clip."""
    variants_per_room: int = 4
    """Noisy samples of each training room held in the bank."""
    refresh_per_step: int = 4
    """Bank samples redrawn after every step."""
    max_rooms: int | None = None
    """Use at most this many training rooms (None: all completed shards)."""
    eval_rooms: int = 64
    """Held-out rooms evaluated."""
    eval_every: int = 250
    """Steps between held-out evaluations."""
    checkpoint_every_s: float = 180.0
    """Seconds between checkpoints."""
    budget_s: float = 3000.0
    """Training time budget (a resumed run counts its earlier time), seconds."""
    seed: int = 0
    """Seed of the initialisation, the bank and the batch stream."""
    threads: int = 1
    """torch CPU threads (the machine is shared: 1 is often faster under load than 2)."""
    network: RGCNConfig = field(default_factory=RGCNConfig)
    """The network."""
    loss: SceneLossConfig = field(default_factory=SceneLossConfig)
    """Eq. 4 weights and the corner data term."""
    sample: SampleConfig = field(default_factory=SampleConfig)
    """Box noise and augmentation of the training samples."""

    @property
    def weights(self) -> Path:
        """The weights file the run writes: ``run_dir/rgcn.pt``, the name the package ships it under."""
        return self.run_dir / SHIPPED_RGCN_WEIGHTS.name


def learning_rate_at(step: int, config: RGCNTrainConfig) -> float:
    """Warm-up then cosine schedule of the learning rate at ``step``."""
    return warmup_cosine_rate(step, config.steps, config.optimiser)


def room_truth(sample: RoomSample) -> RoomTruth:
    """The ground truth of a sample, in its graph frame."""
    targets = sample.targets
    return RoomTruth(boxes=RoomBoxes(targets.center, targets.rotation, targets.extents), symmetry=sample.symmetry,
                     correlation=targets.correlation)


def input_boxes(sample: RoomSample) -> RoomBoxes:
    """The sample's input (unrefined) boxes, graph frame."""
    graph = sample.graph
    return RoomBoxes(graph.center.astype(np.float64), graph.rotation.astype(np.float64),
                     graph.extents.astype(np.float64))


def refine_samples(network: RGCN, samples: list[RoomSample], batch_size: int = 16) -> list[RoomBoxes]:
    """The network's refined boxes (graph frame) and correlations of each sample, in eval mode."""
    was_training = network.training
    network.eval()
    refined: list[RoomBoxes] = []
    with torch.no_grad():
        for start in range(0, len(samples), batch_size):
            chunk = samples[start:start + batch_size]
            output = network(collate([s.graph for s in chunk]))
            for index, sample in enumerate(chunk):
                count = sample.graph.n_objects
                correlation = torch.sigmoid(output.correlation_logit[index, :count, :count]).double().numpy()
                np.fill_diagonal(correlation, 1.0)
                refined.append(RoomBoxes(output.center[index, :count].double().numpy(),
                                         output.rotation[index, :count].double().numpy(),
                                         output.extents[index, :count].double().numpy(), correlation))
    network.train(was_training)
    return refined


def held_out_figures(network: RGCN, samples: list[RoomSample]) -> dict[str, float]:
    """Held-out PA, overlap and floating of the network's refinement."""
    truths = [room_truth(s) for s in samples]
    return refinement_figures(list(zip(refine_samples(network, samples), truths, strict=True)))


def classical_figures(samples: list[RoomSample], records: list[SceneRecord]) -> dict[str, float]:
    """Held-out figures of the classical relation optimisation on the same rooms (world frame inputs)."""
    from common.messages import Layout, Wall
    from common.obb import OBB
    from common.relations import boxes_of
    from services.perception.relate_classical import ClassicalRelate

    relate = ClassicalRelate()
    rooms = []
    for sample, record in zip(samples, records, strict=True):
        origin = sample.graph.origin
        obbs = [OBB(center=record.noisy_center[i], rotation=record.noisy_rotation[i], extents=record.noisy_extents[i],
                    front_known=True) for i in range(record.n_objects)]
        layout = Layout(floor=record.floor, floor_z=record.floor_z,
                        walls=[Wall(p0=p0, p1=p1, height=record.wall_height)
                               for p0, p1 in zip(record.wall_p0, record.wall_p1, strict=True)])
        result = relate.relate(obbs, layout)
        center, rotation, extents = boxes_of(result.obbs)
        rooms.append((RoomBoxes(center - origin, rotation, extents, result.correlation), room_truth(sample)))
    return refinement_figures(rooms)


class SampleBank:
    """Noisy training samples, a few redrawn after every step (module docstring)."""

    def __init__(self, records: list[SceneRecord], config: RGCNTrainConfig, rng: np.random.Generator):
        self.records, self.config, self.rng = records, config, rng
        self.rooms = np.repeat(np.arange(len(records)), config.variants_per_room)
        self.samples = [self._draw(room) for room in self.rooms]

    def _draw(self, room: int) -> RoomSample:
        return training_sample(self.records[room], self.rng, self.config.sample, self.config.network.graph,
                               self.config.loss)

    def batch(self) -> list[RoomSample]:
        return [self.samples[i] for i in self.rng.integers(len(self.samples), size=self.config.batch_size)]

    def refresh(self) -> None:
        for slot in self.rng.integers(len(self.samples), size=self.config.refresh_per_step):
            self.samples[slot] = self._draw(int(self.rooms[slot]))


def train_step(network: RGCN, optimiser: torch.optim.Optimizer, samples: list[RoomSample],
               config: RGCNTrainConfig) -> dict[str, float]:
    """One optimiser step on a batch of samples; the loss and its terms."""
    batch = collate([s.graph for s in samples])
    total, terms = scene_loss(network(batch), batch, [s.targets for s in samples], config.loss,
                              config.network.graph.iou_resolution)
    clipped_step(optimiser, total, network.parameters(), config.optimiser.grad_clip)
    return {"loss": float(total.detach()), **terms}


class TrainingRun(ResumableRun):
    """An RGCN training run's state (:class:`ResumableRun`)."""

    def __init__(self, config: RGCNTrainConfig):
        torch.manual_seed(config.seed)
        super().__init__(RGCN(config.network), config.optimiser, config.run_dir / CHECKPOINT_FILE,
                         network_key="network",
                         identity={"config": config.network.to_json(), "loss": asdict(config.loss)})

    def history_entry(self, figures: dict[str, float]) -> dict[str, float]:
        """The step and the elapsed time (0.1 s), then the figures."""
        return {"step": self.step, "elapsed_s": round(self.elapsed_s, 1), **figures}


def train_rgcn(config: RGCNTrainConfig, resume: bool = True,
               report: TrainingReporter | None = None) -> dict[str, Any]:
    """Train, resuming from the run directory's checkpoint when ``resume`` and there is one, then
    write the weights and the model card there; returns the training record."""
    from services.perception.rgcn.training.model_card import write_rgcn_model_card

    report = report or TrainingReporter()
    torch.set_num_threads(config.threads)
    records, manifest = load_scene_records(config.data_dir, config.max_rooms)
    held_records, held_manifest = load_scene_records(config.held_out_dir, config.eval_rooms)
    if not records or not held_records:
        raise ValueError(f"expected training rooms in {config.data_dir} and held-out rooms in {config.held_out_dir}")
    held_out = [held_out_sample(r, config.sample, config.network.graph, config.loss) for r in held_records]
    run = TrainingRun(config)
    resumed = resume and run.resume()
    report.status(f"drawing the sample bank: {len(records)} rooms x {config.variants_per_room}")
    bank = SampleBank(records, config, np.random.default_rng([config.seed, run.step]))
    before = refinement_figures([(input_boxes(s), room_truth(s)) for s in held_out])

    def take_step() -> dict[str, float]:
        figures = train_step(run.network, run.optimiser, bank.batch(), config)
        bank.refresh()
        return figures

    run.train(config, lambda step, elapsed_s: learning_rate_at(step, config), take_step,
              lambda: held_out_figures(run.network, held_out), report)
    run.save_checkpoint()
    report.status("held-out figures: network, then the classical optimisation")
    after = held_out_figures(run.network, held_out)
    classical = classical_figures(held_out, held_records)
    record = {
        "data": str(config.data_dir), "train_rooms": len(records), "held_out": str(config.held_out_dir),
        "held_out_rooms": len(held_out), "held_out_objects": after["n_objects"],
        "steps": run.step, "batch_size": config.batch_size, "train_time_s": round(run.elapsed_s, 1),
        "threads": config.threads, "cpu_count": os.cpu_count(), "seed": config.seed, "resumed": resumed,
        "network": config.network.to_json(), "object_dim": config.network.graph.object_dim,
        "parameters": parameter_count(run.network), "shape_feature": "classical occupancy descriptor "
        f"{config.sample.descriptor_cells}^3 of the cloud in its input box", "categories": list(CATEGORIES),
        "loss": asdict(config.loss), "noise": asdict(config.sample.noise),
        "catalog_hash": str(manifest["parameters"]["catalog_hash"]),
        "held_out_catalog_hash": str(held_manifest["parameters"]["catalog_hash"]),
        "dataset_parameters": {k: manifest["parameters"][k] for k in ("seed", "split")},
        "held_out_before": before, "held_out_after": after, "held_out_classical": classical,
        "history": run.history, "torch": str(torch.__version__),
    }
    save_rgcn(config.weights, run.network, record)
    write_rgcn_model_card(config.weights, record)
    return record
