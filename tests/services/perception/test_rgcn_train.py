"""RGCN training: a few steps lower the loss, checkpoints resume, held-out figures, learning-rate schedule."""

from __future__ import annotations

import numpy as np
import pytest

from common.catalog import CATEGORIES
from common.geometry import yaw_to_quat

torch = pytest.importorskip("torch")

from services.perception.rgcn.net import RGCNConfig  # noqa: E402
from services.perception.rgcn.scene_graph import SceneGraphConfig  # noqa: E402
from services.perception.rgcn.training.data import SceneRecord, held_out_sample  # noqa: E402
from services.perception.rgcn.training.evaluate import refinement_figures  # noqa: E402
from services.perception.rgcn.training.train import (  # noqa: E402
    RGCNTrainConfig,
    SampleBank,
    TrainingRun,
    held_out_figures,
    input_boxes,
    learning_rate_at,
    room_truth,
    train_step,
)
from services.perception.training_run import OptimiserConfig  # noqa: E402

ROOM = np.array([[0, 0], [5, 0], [5, 4], [0, 4]], float)


def record(seed: int) -> SceneRecord:
    """A room of four boxes standing on the floor, two against walls, one on top of another; face clouds."""
    rng = np.random.default_rng(seed)
    centres = np.array([[1.5, 2.0, 0.4], [3.5, 0.35, 0.5], [3.5, 0.35, 1.15], [0.3, 3.0, 0.45]])
    centres[:, :2] += rng.uniform(-0.2, 0.2, (4, 2)) * [[1, 1], [1, 0], [1, 0], [0, 1]]
    centres[2, 0] = centres[1, 0]
    extents = np.array([[1.0, 0.8, 0.8], [1.2, 0.7, 1.0], [0.3, 0.3, 0.3], [0.6, 1.4, 0.9]])
    points = [(rng.uniform(-0.5, 0.5, (48, 3)) * e + c) for c, e in zip(centres, extents, strict=True)]
    rotation = yaw_to_quat(np.zeros(4))
    return SceneRecord(gt_center=centres, gt_rotation=rotation, gt_extents=extents, noisy_center=centres + 0.08,
                       noisy_rotation=rotation, noisy_extents=extents * 1.1,
                       category=np.array([CATEGORIES.index(c) for c in ("table", "cabinet", "lamp", "bed")]),
                       symmetry=["c2", "none", "inf", "none"], points=points, wall_p0=ROOM,
                       wall_p1=np.roll(ROOM, -1, axis=0), wall_height=2.5, floor=ROOM, floor_z=0.0)


def small_config(tmp_path) -> RGCNTrainConfig:
    return RGCNTrainConfig(run_dir=tmp_path, steps=30, batch_size=4,
                           optimiser=OptimiserConfig(learning_rate=3e-3, warmup_steps=2), variants_per_room=2,
                           refresh_per_step=1, eval_every=10,
                           network=RGCNConfig(graph=SceneGraphConfig(), hidden_dim=32, edge_dim=8, rounds=2))


def test_a_few_training_steps_lower_the_loss(tmp_path):
    torch.set_num_threads(1)
    config = small_config(tmp_path)
    records = [record(seed) for seed in range(4)]
    run = TrainingRun(config)
    bank = SampleBank(records, config, np.random.default_rng(0))
    fixed = bank.batch()
    losses = []
    for step in range(config.steps):
        for group in run.optimiser.param_groups:
            group["lr"] = learning_rate_at(step, config)
        losses.append(train_step(run.network, run.optimiser, fixed, config)["loss"])
    assert np.mean(losses[-5:]) < 0.8 * losses[0]


def test_checkpoints_resume_the_run(tmp_path):
    config = small_config(tmp_path)
    run = TrainingRun(config)
    bank = SampleBank([record(0)], config, np.random.default_rng(0))
    train_step(run.network, run.optimiser, bank.batch(), config)
    run.step, run.elapsed_s, run.history = 1, 2.5, [{"step": 1}]
    run.save_checkpoint()
    resumed = TrainingRun(config)
    assert resumed.resume() and (resumed.step, resumed.elapsed_s, resumed.history) == (1, 2.5, [{"step": 1}])
    for name, value in run.network.state_dict().items():
        torch.testing.assert_close(resumed.network.state_dict()[name], value)
    other = small_config(tmp_path)
    other.network.hidden_dim = 16
    with pytest.raises(ValueError, match="another network"):
        TrainingRun(other).resume()


def test_an_untrained_network_scores_as_its_input(tmp_path):
    config = small_config(tmp_path)
    samples = [held_out_sample(record(seed), config.sample, config.network.graph, config.loss) for seed in range(2)]
    before = refinement_figures([(input_boxes(s), room_truth(s)) for s in samples])
    assert before["n_objects"] == 8 and before["pa"] == pytest.approx(1.0)  # 8 cm x 3 and 10 % scale: within 0.2
    after = held_out_figures(TrainingRun(config).network, samples)
    for name in ("pa", "overlap", "floating_m"):
        assert after[name] == pytest.approx(before[name], abs=1e-5)


def test_the_learning_rate_warms_up_then_decays(tmp_path):
    config = small_config(tmp_path)
    assert learning_rate_at(0, config) == pytest.approx(config.optimiser.learning_rate / 2)
    assert learning_rate_at(2, config) == pytest.approx(config.optimiser.learning_rate)
    assert learning_rate_at(config.steps, config) == pytest.approx(0.05 * config.optimiser.learning_rate)
