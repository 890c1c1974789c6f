"""The slot for a user's own segmentation model: exported TorchScript or ONNX heads (issue 14).

A model file stands in for :class:`services.segmentation.net.SegmentationNet` when it computes
what :meth:`SegmentationNet.predict` does: a (B, 4, H, W) float32 batch of
:func:`services.segmentation.net.network_input` frames in (RGB in [-0.5, 0.5], depth in metres /
DEPTH_NORMALISER_M), three outputs back at the input size: semantic logits (B, C, H, W) with
C = len(CATEGORIES) + 1 (background first), centre heat (B, 1, H, W) and offsets (B, 2, H, W)
(dx, dy in input pixels). The model runs at one fixed input size (``model_input_size``); frames of
any size are resized to it and the instances grouped as the network's are
(:class:`services.segmentation.learned.HeadsSegmenter`).

TorchScript files (``.pt``, ``.ts``) load with :func:`torch.jit.load`; ONNX files (``.onnx``) run in
onnxruntime on its CPU provider. :func:`export_torchscript` and :func:`export_onnx` write ours in
either form (``recompose segmentation export``): a trace, and torch's ONNX exporter (opset 18,
which needs the onnx and onnxscript packages of the workstation extra), both with a dynamic batch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from common.catalog import CATEGORIES
from services.segmentation.net import SegmentationNet

TORCHSCRIPT_SUFFIXES = (".pt", ".ts")
ONNX_SUFFIXES = (".onnx",)
OUTPUT_NAMES = ("semantic", "centre", "offsets")
"""Names of the exported outputs, in :meth:`SegmentationNet.predict` order."""
MAX_EXPORT_BATCH = 256
"""Largest batch an ONNX export declares (a bound torch.export needs)."""


class Predict(nn.Module):
    """:meth:`SegmentationNet.predict` as a module's forward: what an export traces."""

    def __init__(self, network: SegmentationNet):
        super().__init__()
        self.network = network

    def forward(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.network.predict(inputs)


def _example_input(network: SegmentationNet) -> torch.Tensor:
    parameter = next(network.parameters())
    return torch.zeros((1, 4, network.config.height, network.config.width), dtype=torch.float32,
                       device=parameter.device)


def export_torchscript(network: SegmentationNet, path: Path | str) -> Path:
    """Write the network's ``predict`` as a traced TorchScript module at its input size (any batch)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = Predict(network).eval()
    with torch.no_grad():
        traced = torch.jit.trace(module, _example_input(network), check_trace=False)
    traced.save(str(path))
    return path


def export_onnx(network: SegmentationNet, path: Path | str) -> Path:
    """Write the network's ``predict`` as an ONNX model at its input size, batch dimension dynamic."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = Predict(network).eval()
    batch = torch.export.Dim("batch", min=1, max=MAX_EXPORT_BATCH)
    with torch.no_grad():
        torch.onnx.export(module, (_example_input(network),), str(path), input_names=["input"],
                          output_names=list(OUTPUT_NAMES), dynamic_shapes={"inputs": {0: batch}},
                          dynamo=True, verbose=False)
    return path


class TorchScriptHeads:
    """The heads of a TorchScript model file, without gradients, on a device.

    The graph runs without TorchScript's profiling optimisations: on a CPU convolution network
    they gain nothing measurable, and their warm-up took ~0.8 s a call for the first eight calls.
    """

    def __init__(self, path: Path | str, device: str = "cpu"):
        self.module = torch.jit.load(str(path), map_location=device).eval()
        self.device = device

    def __call__(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        batch = torch.from_numpy(np.ascontiguousarray(inputs, np.float32)).to(self.device)
        with torch.no_grad(), torch.jit.optimized_execution(False):
            outputs = self.module(batch)
        return _three(tuple(output.cpu().numpy() for output in outputs), inputs.shape)


class OnnxHeads:
    """The heads of an ONNX model file in an onnxruntime session on the CPU provider."""

    def __init__(self, path: Path | str, threads: int = 1):
        import onnxruntime

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = max(1, threads)
        options.inter_op_num_threads = 1
        self.session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        inputs = self.session.get_inputs()
        if len(inputs) != 1:
            raise ValueError(f"{path}: expected a model with one input (B, 4, H, W), got {len(inputs)}")
        self.input_name = inputs[0].name

    def __call__(self, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        outputs = self.session.run(None, {self.input_name: np.ascontiguousarray(inputs, np.float32)})
        return _three(tuple(outputs), inputs.shape)


def _three(outputs: tuple[np.ndarray, ...], input_shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The outputs, checked to be the three heads at the input's batch and size."""
    if len(outputs) != 3:
        raise ValueError(f"the model gave {len(outputs)} outputs, expected 3 ({', '.join(OUTPUT_NAMES)})")
    batch, _, height, width = input_shape
    for name, output, channels in zip(OUTPUT_NAMES, outputs, (len(CATEGORIES) + 1, 1, 2), strict=True):
        if tuple(output.shape) != (batch, channels, height, width):
            raise ValueError(f"the model's {name} output is {tuple(output.shape)}, expected "
                             f"{(batch, channels, height, width)}")
    return tuple(np.asarray(output, np.float32) for output in outputs)


def load_heads(path: Path | str, device: str = "cpu", threads: int = 1) -> TorchScriptHeads | OnnxHeads:
    """The heads of a model file, by its suffix (ValueError for an unknown one or a missing file)."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise ValueError(f"model_file {path} does not exist")
    suffix = path.suffix.lower()
    if suffix in TORCHSCRIPT_SUFFIXES:
        return TorchScriptHeads(path, device)
    if suffix in ONNX_SUFFIXES:
        return OnnxHeads(path, threads)
    raise ValueError(f"model_file {path}: expected a TorchScript ({', '.join(TORCHSCRIPT_SUFFIXES)}) "
                     f"or ONNX ({', '.join(ONNX_SUFFIXES)}) file")
