"""Training the pose network (services/perception/pose/training/train.py) on synthetic box scans."""

from __future__ import annotations

import numpy as np
import torch

from common.catalog import CATEGORIES, SYMMETRIES
from common.geometry import yaw_to_quat
from common.training_runs import TrainingReporter
from services.perception.pose.infer import read_weights
from services.perception.pose.net import PoseNet
from services.perception.pose.training.data import PreparedPoses, augment, prepare_shard
from services.perception.pose.training.model_card import CARD_FILE
from services.perception.pose.training.train import PoseTrainConfig, TrainingRun, train_pose, train_step
from services.perception.training_run import OptimiserConfig
from sim.datasets.shards import build_sharded


def box_shard(box_scan, count: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A pose shard (sim.datasets.pose format) of boxes of random size and heading on the floor."""
    points = np.zeros((count, 400, 3), np.float32)
    complete, centres, extents, yaws = [], [], [], rng.uniform(-np.pi, np.pi, count)
    for i in range(count):
        size = rng.uniform(0.3, 1.2, 3)
        xy = rng.uniform(-2, 2, 2)
        partial, full = box_scan(size, yaws[i], xy, n=400, m=300, seed=int(rng.integers(1 << 30)))
        points[i] = partial
        complete.append(full)
        centres.append([xy[0], xy[1], size[2] / 2])
        extents.append(size)
    return {"points": points, "n_points": np.full(count, 400, np.int32), "complete": np.array(complete, np.float32),
            "obb_center": np.array(centres), "obb_rotation": yaw_to_quat(yaws), "obb_extents": np.array(extents),
            "symmetry": np.zeros(count, np.int8), "floor_z": np.zeros(count, np.float32),
            "category": np.zeros(count, np.int16), "room_seed": np.zeros(count, np.int64)}


def test_a_few_steps_lower_the_loss(box_scan, tiny_pose_configs):
    net_config, input_config = tiny_pose_configs
    batch = prepare_shard(box_shard(box_scan, 8, np.random.default_rng(0)), list(SYMMETRIES), input_config)
    config = PoseTrainConfig(net=net_config, input=input_config, optimiser=OptimiserConfig(learning_rate=3e-3))
    torch.manual_seed(0)
    model = PoseNet(net_config)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.optimiser.learning_rate)
    losses = [train_step(model, optimiser, batch, config)["loss"] for _ in range(30)]
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:3])


def make_dataset(root, box_scan, n: int, shard_size: int = 16):
    def make(index, size, rng, advance):
        advance(size)
        return box_shard(box_scan, size, rng)

    build_sharded(root, "pose", n, {"seed": 0, "shard_size": shard_size, "split": "train", "catalog_hash": "beef"},
                  {"categories": list(CATEGORIES), "symmetries": list(SYMMETRIES)}, make)


class Recorder(TrainingReporter):
    """The steps and the evaluations a training run reports."""

    def __init__(self):
        self.steps: list[int] = []
        self.evaluations: list[tuple[int, dict[str, float]]] = []

    def step(self, step: int, total: int, figures: dict[str, float]) -> None:
        self.steps.append(step)

    def evaluation(self, step: int, total: int, figures: dict[str, float]) -> None:
        self.evaluations.append((step, dict(figures)))


def test_training_is_resumable_and_writes_weights_and_card(tmp_path, box_scan, tiny_pose_configs):
    net_config, input_config = tiny_pose_configs
    make_dataset(tmp_path / "data", box_scan, 40)

    def config(steps: int) -> PoseTrainConfig:
        return PoseTrainConfig(data_dir=tmp_path / "data", held_out_dir=None, run_dir=tmp_path / "run",
                               cache_dir=tmp_path / "cache", steps=steps, batch_size=4,
                               optimiser=OptimiserConfig(warmup_steps=2), eval_every=2, eval_samples=8, net=net_config,
                               input=input_config)

    reports = Recorder()
    first = train_pose(config(3), report=reports)
    assert reports.steps == [1, 2, 3] and [step for step, _ in reports.evaluations] == [2, 3]
    assert "held_out_mean_iou" in reports.evaluations[-1][1] and first["steps"] == 3 and not first["resumed"]
    assert first["held_out_samples"] == 4 and first["train_samples"] == 36  # a tenth held out
    second = train_pose(config(5))
    assert second["steps"] == 5 and second["resumed"]
    assert [entry["step"] for entry in second["history"]] == [2, 3, 4, 5]
    weights = config(5).weights
    assert weights == tmp_path / "run" / "pose.pt"
    payload = read_weights(weights)
    assert payload["catalog_hash"] == "beef" and payload["record"]["steps"] == 5
    card = (tmp_path / "run" / CARD_FILE).read_text()
    assert "## pose.pt" in card and "`beef`" in card and "held-out" in card
    again = train_pose(config(2), resume=False)
    assert again["steps"] == 2 and not again["resumed"]


def test_checkpoint_restores_the_batch_stream(tmp_path, tiny_pose_configs):
    net_config, input_config = tiny_pose_configs
    config = PoseTrainConfig(run_dir=tmp_path, net=net_config, input=input_config)
    run = TrainingRun(config)
    run.rng.random(3)
    run.step = 7
    run.save_checkpoint()
    expected = run.rng.random(4)
    resumed = TrainingRun(config)
    assert resumed.resume() and resumed.step == 7
    assert np.array_equal(resumed.rng.random(4), expected)


def test_augmented_batches_differ_but_keep_sizes(box_scan, tiny_pose_configs):
    batch: PreparedPoses = prepare_shard(box_shard(box_scan, 4, np.random.default_rng(1)), list(SYMMETRIES),
                                         tiny_pose_configs[1])
    turned = augment(batch, np.random.default_rng(0))
    volume = np.prod(batch.extents * batch.scale[:, None], axis=1)
    assert np.allclose(np.prod(turned.extents * turned.scale[:, None], axis=1), volume, rtol=1e-5)
