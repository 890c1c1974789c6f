"""The segmentation worker's logic, without transport: config, request checks, presets, device (issue 14).

:class:`SegmentationWorker` answers segment requests (the segmenter in front of fusion, paper §3)
with the preset registry's implementations (:mod:`services.segmentation.presets`), each built on
first use and kept; a request's ``preset`` "" gets the best available one. Requests are checked
before any work: no frames or too many, a frame too large or whose colour and depth disagree, K
that is no finite pinhole with positive focal lengths and its principal point inside the image, a
non-finite pose, a depth scale out of range, or an unknown preset raise
:class:`common.runtime.BadRequest` (the runtime answers ``bad_request``) naming the frame and the
field. All-invalid depth is fine (no instances). A segmenter with ``segment_many`` gets the
request's frames as one batch. The torch device is CUDA when present unless configured, with
``torch_threads`` threads; torch is imported only when an implementation needs it.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common.logs import event
from common.rpc_messages import SegmentFrame, SegmentReply, SegmentRequest
from common.runtime import BadRequest
from common.torch_device import resolve_device
from services.segmentation.classical import ClassicalSegmenterConfig
from services.segmentation.grouping import GroupingConfig
from services.segmentation.instances import to_frame_masks
from services.segmentation.presets import PRESETS, UnknownPreset, choose_preset

log = logging.getLogger("services.segmentation")


@dataclass
class SegmentationConfig:
    """The segmentation worker's config section (``services.segmentation``)."""

    classical: ClassicalSegmenterConfig = field(default_factory=ClassicalSegmenterConfig)
    """The classical segmenter (the ``classical`` preset)."""
    device: str = "auto"
    """Torch device: "auto" (CUDA when present), "cpu", "cuda" or "cuda:N"."""
    torch_threads: int = 1
    """Threads torch (and onnxruntime) may use in this worker. 1: on the 2-core machine, with another
    process busy on the cores, 2 threads fell from 13.5 to 1.4 frames/s (docs/segmentation.md); scale
    out with workers instead, and raise it only on cores the worker has to itself."""
    max_frames: int = 16
    """Most frames one request may carry."""
    max_pixels: int = 1280 * 800
    """Most pixels (width x height) of one frame."""
    weights: str = ""
    """Network weights of the ``learned`` preset ("" = the shipped services/segmentation/weights/segmentation.pt)."""
    model_file: str = ""
    """A user's exported model, TorchScript (.pt, .ts) or ONNX (.onnx), served as the ``model`` preset
    ("" = none); a configured model is the default preset."""
    model_input_size: tuple[int, int] = (160, 120)
    """(width, height) pixels the model file takes; frames are resized to it."""
    model_grouping: GroupingConfig = field(default_factory=GroupingConfig)
    """How the model file's heads become instances."""
    catalog_dir: str = ""
    """Catalog whose hash the learned weights are checked against ("" = common.catalog.default_catalog_dir());
    only its index.json is read."""
    strict_catalog: bool = False
    """Refuse weights trained on another catalog, or with no catalog index to check them against,
    instead of warning (CatalogMismatch)."""


class SegmentationWorker:
    """Serves segment requests (one per call, from one thread)."""

    def __init__(self, config: SegmentationConfig | None = None, presets: dict | None = None):
        self.config = config or SegmentationConfig()
        self.presets = PRESETS if presets is None else presets
        self.counters: dict[str, int] = {"frames": 0, "instances": 0}
        self._device: str | None = None
        self._implementations: dict[str, Any] = {}

    @property
    def device(self) -> str:
        """The resolved torch device (resolving imports torch and sets its thread count)."""
        if self._device is None:
            self._device = resolve_device(self.config.device, self.config.torch_threads)
            event(log, logging.INFO, "device", device=self._device, threads=max(1, self.config.torch_threads))
        return self._device

    def implementation(self, requested: str) -> tuple[str, Any]:
        """(preset name, segmenter) serving a request's ``preset``."""
        try:
            name = choose_preset(requested, self.config, self.presets)
        except UnknownPreset as exc:
            raise BadRequest(str(exc)) from exc
        if name not in self._implementations:
            device = "cpu" if name == "classical" else self.device
            self._implementations[name] = self.presets[name].build(self.config, device)
            event(log, logging.INFO, "implementation ready", preset=name, device=device)
        return name, self._implementations[name]

    def segment(self, request: SegmentRequest) -> SegmentReply:
        """Instance masks of every frame of the request, in order."""
        check_segment_request(request, self.config)
        name, segmenter = self.implementation(request.preset)
        started = time.perf_counter()
        if hasattr(segmenter, "segment_many"):
            instances = segmenter.segment_many(request.frames)
        else:
            instances = [segmenter.segment(frame) for frame in request.frames]
        results = [to_frame_masks(frame_instances) for frame_instances in instances]
        found = sum(len(result.instances) for result in results)
        self.counters["frames"] += len(results)
        self.counters["instances"] += found
        event(log, logging.DEBUG, "segment", preset=name, frames=len(results), instances=found,
              ms=round((time.perf_counter() - started) * 1e3, 1))
        return SegmentReply(results=results, implementation=name)


def check_segment_request(request: SegmentRequest, config: SegmentationConfig) -> None:
    """BadRequest unless the request holds 1..max_frames frames that :func:`check_frame` accepts."""
    if not request.frames:
        raise BadRequest("frames: expected at least one frame, got none")
    if len(request.frames) > config.max_frames:
        raise BadRequest(f"frames: at most {config.max_frames} per request, got {len(request.frames)}")
    for index, frame in enumerate(request.frames):
        check_frame(frame, index, config)


def check_frame(frame: SegmentFrame, index: int, config: SegmentationConfig) -> None:
    """BadRequest naming ``frames[index]`` and the field unless the frame can be segmented."""
    where = f"frames[{index}]"
    color, depth = np.asarray(frame.color), np.asarray(frame.depth)
    if depth.ndim != 2 or depth.dtype != np.uint16:
        raise BadRequest(f"{where}.depth: expected (H, W) uint16, got {depth.shape} {depth.dtype}")
    height, width = depth.shape
    if color.shape != (height, width, 3) or color.dtype != np.uint8:
        raise BadRequest(f"{where}.color: expected ({height}, {width}, 3) uint8 like depth, got {color.shape} {color.dtype}")
    if height < 2 or width < 2:
        raise BadRequest(f"{where}: expected at least 2x2 pixels, got {width}x{height}")
    if height * width > config.max_pixels:
        raise BadRequest(f"{where}: {width}x{height} = {height * width} pixels exceed max_pixels {config.max_pixels}")
    K = np.asarray(frame.K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise BadRequest(f"{where}.K: expected a finite (3, 3) matrix, got shape {K.shape}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise BadRequest(f"{where}.K: focal lengths must be positive, got fx {K[0, 0]:g}, fy {K[1, 1]:g}")
    if K[1, 0] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        raise BadRequest(f"{where}.K: expected a pinhole [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    if not (0 <= K[0, 2] < width and 0 <= K[1, 2] < height):
        raise BadRequest(f"{where}.K: principal point ({K[0, 2]:g}, {K[1, 2]:g}) lies outside the "
                         f"{width}x{height} image")
    pose = np.asarray(frame.T_world_cam, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise BadRequest(f"{where}.T_world_cam: expected a finite (4, 4) transform")
    scale = frame.depth_scale
    if not (isinstance(scale, (int, float)) and np.isfinite(scale) and 1e-6 <= scale <= 1.0):
        raise BadRequest(f"{where}.depth_scale: expected metres per unit in [1e-6, 1], got {scale!r}")
