"""The segmentation worker without transport: replies, batching, presets, bad requests."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.rpc_messages import SegmentFrame, SegmentRequest
from common.runtime import BadRequest
from services.segmentation.instances import Instances
from services.segmentation.presets import PRESETS, Preset, UnknownPreset, choose_preset
from services.segmentation.worker import SegmentationConfig, SegmentationWorker, check_frame

from .conftest import box_frame, box_region


class Recorder:
    """A segmenter that records how it was called and labels every valid-depth pixel as one instance."""

    def __init__(self, batched: bool):
        self.calls: list[int] = []
        if batched:
            self.segment_many = lambda frames: (self.calls.append(len(frames)), [self.one(f) for f in frames])[1]

    @staticmethod
    def one(frame: SegmentFrame) -> Instances:
        mask = (np.asarray(frame.depth) > 0).astype(np.int32)
        scores = np.zeros((1, 14), np.float32)
        scores[0, 3] = 1.0
        return Instances(mask=mask, category_scores=scores, scores=np.array([0.8], np.float32))

    def segment(self, frame: SegmentFrame) -> Instances:
        self.calls.append(1)
        return self.one(frame)


def registry(batched: bool) -> tuple[dict[str, Preset], Recorder]:
    recorder = Recorder(batched)
    return {"classical": PRESETS["classical"], "fake": Preset(rank=5, build=lambda config, device: recorder)}, recorder


@pytest.mark.parametrize("batched", [True, False])
def test_frames_are_answered_in_order_in_one_batch_when_the_segmenter_batches(batched):
    presets, recorder = registry(batched)
    worker = SegmentationWorker(SegmentationConfig(device="cpu"), presets)
    frames = [box_frame(80, 60), box_frame(40, 30), box_frame(16, 12)]
    frames[1].depth[:] = 0
    reply = worker.segment(SegmentRequest(frames=frames))
    assert reply.implementation == "fake"
    assert recorder.calls == ([3] if batched else [1, 1, 1])
    assert [r.instance_mask.shape for r in reply.results] == [(60, 80), (30, 40), (12, 16)]
    assert [len(r.instances) for r in reply.results] == [1, 0, 1]  # frame 1 has no valid depth: no instance
    label = reply.results[0].instances[0]
    assert (label.label, label.score) == (1, pytest.approx(0.8)) and label.category_scores == {label.category: 1.0}
    assert worker.counters == {"frames": 3, "instances": 2}


def test_the_classical_preset_finds_the_box_in_front_of_the_wall():
    worker = SegmentationWorker(SegmentationConfig(device="cpu"))
    frame = box_frame(160, 120)
    reply = worker.segment(SegmentRequest(frames=[frame, box_frame(80, 60)], preset="classical"))
    assert reply.implementation == "classical" and len(reply.results) == 2
    for result, (width, height) in zip(reply.results, [(160, 120), (80, 60)], strict=True):
        truth = np.zeros((height, width), bool)
        truth[box_region(width, height)] = True
        (label,) = result.instances
        found = result.instance_mask == label.label
        assert (found & truth).sum() / (found | truth).sum() > 0.9
    empty = box_frame(80, 60)
    empty.depth[:] = 0
    blank = worker.segment(SegmentRequest(frames=[empty], preset="classical")).results[0]
    assert blank.instances == [] and not blank.instance_mask.any()


def test_preset_choice_prefers_a_configured_model_then_weights_then_classical(tmp_path, random_weights):
    missing = SegmentationConfig(weights=str(tmp_path / "none.pt"))
    assert choose_preset("", missing) == "classical"
    assert choose_preset("", SegmentationConfig(weights=str(random_weights))) == "learned"
    configured = SegmentationConfig(weights=str(random_weights), model_file=str(tmp_path / "m.onnx"))
    assert choose_preset("", configured) == "model"
    assert choose_preset("classical", configured) == "classical"
    with pytest.raises(UnknownPreset, match="'learned' is not available here .no weights file .*none.pt"):
        choose_preset("learned", missing)
    with pytest.raises(UnknownPreset, match="'model' is not available here .no model_file"):
        choose_preset("model", missing)
    with pytest.raises(UnknownPreset, match="no preset 'oracle'; known: classical, learned, model"):
        choose_preset("oracle", missing)


def test_the_learned_preset_serves_configured_weights_at_the_frame_size(random_weights):
    worker = SegmentationWorker(SegmentationConfig(device="cpu", torch_threads=1, weights=str(random_weights)))
    reply = worker.segment(SegmentRequest(frames=[box_frame(160, 120), box_frame(80, 60)]))
    assert reply.implementation == "learned"
    assert [r.instance_mask.shape for r in reply.results] == [(120, 160), (60, 80)]
    for result in reply.results:
        labels = set(np.unique(result.instance_mask).tolist()) - {0}
        assert labels == {i.label for i in result.instances}
        assert all(abs(sum(i.category_scores.values()) - 1) < 1e-5 for i in result.instances)


def bad(**changes) -> SegmentFrame:
    return dataclasses.replace(box_frame(80, 60), **changes)


K80 = box_frame(80, 60).K


@pytest.mark.parametrize(("frame", "reason"), [
    (bad(depth=np.zeros((60, 81), np.uint16)), r"frames\[1\].color: expected \(60, 81, 3\) uint8 like depth"),
    (bad(depth=np.zeros((60, 80), np.float32)), r"frames\[1\].depth: expected \(H, W\) uint16"),
    (bad(color=np.zeros((60, 80), np.uint8)), r"frames\[1\].color: expected"),
    (bad(K=K80 * np.array([[-1, 1, 1], [1, 1, 1], [1, 1, 1]])), r"frames\[1\].K: focal lengths must be positive"),
    (bad(K=np.where(np.eye(3) > 0, np.nan, K80)), r"frames\[1\].K: expected a finite"),
    (bad(K=K80 + np.array([[0, 0, 0], [0, 0, 0], [0, 0.5, 0]])), r"frames\[1\].K: expected a pinhole"),
    (bad(K=K80 + np.array([[0, 0, 80], [0, 0, 0], [0, 0, 0]])), r"frames\[1\].K: principal point \(120, 30\) lies outside"),
    (bad(depth_scale=0.0), r"frames\[1\].depth_scale"),
    (bad(depth_scale=float("nan")), r"frames\[1\].depth_scale"),
    (bad(T_world_cam=np.full((4, 4), np.inf)), r"frames\[1\].T_world_cam"),
    (bad(color=np.zeros((1300, 1000, 3), np.uint8), depth=np.zeros((1300, 1000), np.uint16)),
     r"frames\[1\]: 1000x1300 = 1300000 pixels exceed max_pixels 1024000"),
])
def test_bad_frames_are_rejected_naming_the_frame_and_field(frame, reason):
    worker = SegmentationWorker(SegmentationConfig(device="cpu"))
    with pytest.raises(BadRequest, match=reason):
        worker.segment(SegmentRequest(frames=[box_frame(), frame], preset="classical"))
    assert worker.counters["frames"] == 0


def test_bad_requests_are_rejected_before_any_work():
    presets, recorder = registry(True)
    worker = SegmentationWorker(SegmentationConfig(device="cpu", max_frames=2), presets)
    with pytest.raises(BadRequest, match="frames: expected at least one frame, got none"):
        worker.segment(SegmentRequest(frames=[]))
    with pytest.raises(BadRequest, match="frames: at most 2 per request, got 3"):
        worker.segment(SegmentRequest(frames=[box_frame()] * 3))
    with pytest.raises(BadRequest, match="no preset 'nonsense'; known: classical, fake"):
        worker.segment(SegmentRequest(frames=[box_frame()], preset="nonsense"))
    assert recorder.calls == []


FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)


def likely(valid: st.SearchStrategy) -> st.SearchStrategy:
    """Mostly values of ``valid``, sometimes any float (NaN and infinities included)."""
    return st.one_of(valid, valid, FLOATS)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(height=st.integers(0, 40), width=st.integers(0, 40), color_height=st.one_of(st.none(), st.integers(0, 40)),
       focal=st.tuples(likely(st.floats(0.5, 500)), likely(st.floats(0.5, 500))),
       centre=st.tuples(likely(st.floats(0, 40)), likely(st.floats(0, 40))),
       bottom=st.sampled_from([(0.0, 0.0, 1.0), (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 1.0, 1.0)]),
       scale=likely(st.floats(1e-6, 1.0)))
def test_fuzzed_frames_are_either_accepted_whole_or_rejected_with_bad_request(height, width, color_height, focal, centre,
                                                                             bottom, scale):
    color_height = height if color_height is None else color_height
    K = np.array([[focal[0], 0.0, centre[0]], [0.0, focal[1], centre[1]], bottom])
    frame = SegmentFrame(K=K, color=np.zeros((color_height, width, 3), np.uint8),
                         depth=np.ones((height, width), np.uint16), depth_scale=scale)
    try:
        check_frame(frame, 0, SegmentationConfig())
    except BadRequest as exc:
        assert str(exc).startswith("frames[0]")
        return
    assert height == color_height and height >= 2 and width >= 2 and 1e-6 <= scale <= 1
    assert np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and 0 <= K[0, 2] < width and 0 <= K[1, 2] < height
    assert tuple(K[2]) == (0, 0, 1)
    Recorder.one(frame)  # what passed is a frame a segmenter can work on
