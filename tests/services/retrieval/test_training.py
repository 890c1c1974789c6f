"""Joint training: the losses, resuming from a checkpoint, held-out figures, export."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from services.retrieval.networks import NetworkConfig, RetrievalNetwork
from services.retrieval.training import (
    TrainConfig,
    contrast_set,
    evaluate,
    export,
    info_nce,
    occupancy_iou,
    train,
)
from services.retrieval.training_data import ScanSet
from services.retrieval.weights import load_weights

TINY = NetworkConfig(points=64, point_widths=(16, 32), latent_dim=16, decoder_width=64)


def test_info_nce_against_a_hand_computed_case():
    models = torch.eye(2)
    scans = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    expected = math.log(1 + math.exp(-1 / 0.5))  # the true model's logit 2, the other's 0
    assert float(info_nce(scans, models, torch.tensor([0, 1]), 0.5)) == pytest.approx(expected)


def test_occupancy_iou_and_contrast_set():
    target = torch.tensor([[1.0, 1.0, 0.0, 0.0]])
    assert occupancy_iou(torch.tensor([[0.9, 0.2, 0.7, 0.1]]), target) == pytest.approx(1 / 3)
    contrasted, targets = contrast_set(np.array([5, 2, 5]), np.arange(10), 6, torch.Generator().manual_seed(0))
    assert len(contrasted) == 6 and len(set(contrasted.tolist())) == 6
    assert contrasted[targets.numpy()].tolist() == [5, 2, 5]


def test_a_resumed_run_ends_with_the_same_weights(tiny_bank, scan_arrays, tmp_path, monkeypatch):
    from services.retrieval import training

    scans = ScanSet.from_arrays(scan_arrays("train", 2, 0), tiny_bank, 256, np.random.default_rng(0))
    config = TrainConfig(network=TINY, steps=8, batch_size=8, contrast_models=8, eval_every=4, checkpoint_every=4,
                         warmup_steps=2)
    straight = train(scans, tiny_bank, config, tmp_path / "a")
    save = training._save_checkpoint

    def save_then_crash(*args, **kwargs):
        save(*args, **kwargs)
        raise KeyboardInterrupt  # the run dies right after its first checkpoint (step 4)

    monkeypatch.setattr(training, "_save_checkpoint", save_then_crash)
    with pytest.raises(KeyboardInterrupt):
        train(scans, tiny_bank, config, tmp_path / "b")
    monkeypatch.setattr(training, "_save_checkpoint", save)
    resumed = train(scans, tiny_bank, config, tmp_path / "b")
    assert resumed.steps == 8
    for name, value in straight.network.state_dict().items():
        torch.testing.assert_close(resumed.network.state_dict()[name], value)
    other = TrainConfig(**{**config.__dict__, "learning_rate": 0.5})
    with pytest.raises(ValueError, match="another config"):
        train(scans, tiny_bank, other, tmp_path / "b")


def test_training_refuses_test_split_scans(tiny_bank, scan_arrays, tmp_path):
    scans = ScanSet.from_arrays(scan_arrays("test", 1, 0), tiny_bank, 256, np.random.default_rng(0))
    with pytest.raises(ValueError, match="test-split"):
        train(scans, tiny_bank, TrainConfig(network=TINY, steps=1), tmp_path)


def test_a_short_training_learns_and_exports(small_training, tiny_bank, scan_arrays, tmp_path):
    result, config = small_training
    fresh = ScanSet.from_arrays(scan_arrays("train", 2, 5), tiny_bank, 1024, np.random.default_rng(0))
    torch.manual_seed(0)
    untrained = evaluate(RetrievalNetwork(config.network), fresh, tiny_bank)
    trained = evaluate(result.network, fresh, tiny_bank)
    assert trained["top1_category"] > max(0.5, untrained["top1_category"] + 0.2)
    assert trained["occupancy_iou"] > untrained["occupancy_iou"] + 0.1
    weights = tmp_path / "weights" / "retrieval.pt"
    metadata = export(result, config, tiny_bank, weights, {"train": ["raycast scans"]})
    card = (tmp_path / "weights" / "MODEL_CARD.md").read_text()
    assert tiny_bank.catalog_hash in card and "raycast scans" in card
    network, loaded = load_weights(weights)
    assert loaded["catalog_hash"] == tiny_bank.catalog_hash == metadata["catalog_hash"]
    points, extents = torch.rand(3, 128, 3) - 0.5, torch.zeros(3, 3)
    torch.testing.assert_close(network.encode_scans(points, extents), result.network.encode_scans(points, extents))
