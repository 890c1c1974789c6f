"""A user's model slot: TorchScript and ONNX exports of our network give the native model's heads and masks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from common.rpc_messages import SegmentRequest
from services.segmentation.exported import (
    OnnxHeads,
    TorchScriptHeads,
    export_onnx,
    export_torchscript,
    load_heads,
)
from services.segmentation.learned import HeadsSegmenter, NetworkHeads, load_weights
from services.segmentation.worker import SegmentationConfig, SegmentationWorker

from .conftest import box_frame


@pytest.fixture(scope="module")
def native(random_weights):
    network, metadata = load_weights(random_weights)
    return network, metadata


@pytest.fixture(scope="module")
def inputs():
    rng = np.random.default_rng(1)
    batch = rng.uniform(-0.5, 0.5, (3, 4, 60, 80)).astype(np.float32)
    batch[:, 3] = rng.uniform(0, 1, (3, 60, 80))
    return batch


def agreement(first: np.ndarray, second: np.ndarray) -> float:
    return float((first == second).mean())


def check_same_as_native(heads, network, inputs) -> None:
    expected = NetworkHeads(network, "cpu")(inputs)
    for got, want in zip(heads(inputs), expected, strict=True):
        assert got.shape == want.shape and got.dtype == np.float32
        np.testing.assert_allclose(got, want, atol=1e-4, rtol=0)
    single = heads(inputs[:1])  # the batch size is free
    np.testing.assert_allclose(single[1], expected[1][:1], atol=1e-4, rtol=0)


def check_same_masks(config: SegmentationConfig, random_weights) -> None:
    frames = [box_frame(160, 120, seed=i) for i in range(3)]
    native_worker = SegmentationWorker(SegmentationConfig(device="cpu", torch_threads=1, weights=str(random_weights)))
    exported_worker = SegmentationWorker(config)
    want = native_worker.segment(SegmentRequest(frames=frames))
    got = exported_worker.segment(SegmentRequest(frames=frames))
    assert (want.implementation, got.implementation) == ("learned", "model")
    for mine, theirs in zip(got.results, want.results, strict=True):
        assert agreement(mine.instance_mask, theirs.instance_mask) >= 0.99
        assert len(mine.instances) == len(theirs.instances) > 0


def test_torchscript_export_gives_the_native_heads_and_masks(native, inputs, random_weights, tmp_path):
    network, metadata = native
    path = export_torchscript(network, tmp_path / "segmentation.ts")
    heads = load_heads(path)
    assert isinstance(heads, TorchScriptHeads)
    check_same_as_native(heads, network, inputs)
    check_same_masks(SegmentationConfig(device="cpu", torch_threads=1, model_file=str(path), model_input_size=(80, 60),
                                        model_grouping=HeadsSegmenter.from_weights(random_weights).grouping),
                     random_weights)


@pytest.mark.slow  # about half a minute of export; CI checks the TorchScript path
def test_onnx_export_gives_the_native_heads_and_masks(native, inputs, random_weights, tmp_path):
    network, metadata = native
    path = export_onnx(network, tmp_path / "segmentation.onnx")
    heads = load_heads(path, threads=1)
    assert isinstance(heads, OnnxHeads)
    check_same_as_native(heads, network, inputs)
    check_same_masks(SegmentationConfig(device="cpu", torch_threads=1, model_file=str(path), model_input_size=(80, 60),
                                        model_grouping=HeadsSegmenter.from_weights(random_weights).grouping),
                     random_weights)


def test_a_model_file_of_the_wrong_kind_or_shape_is_refused(native, tmp_path):
    network, _ = native
    with pytest.raises(ValueError, match="does not exist"):
        load_heads(tmp_path / "absent.onnx")
    (tmp_path / "model.bin").write_bytes(b"\0")
    with pytest.raises(ValueError, match="expected a TorchScript"):
        load_heads(tmp_path / "model.bin")
    half = tmp_path / "forward.pt"  # a user's slip: the half-resolution forward exported instead of predict
    torch.jit.trace(network, torch.zeros(1, 4, 60, 80), check_trace=False).save(str(half))
    with pytest.raises(ValueError, match=r"semantic output is \(1, 15, 30, 40\), expected \(1, 15, 60, 80\)"):
        load_heads(half)(np.zeros((1, 4, 60, 80), np.float32))
