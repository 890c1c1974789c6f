"""Fusion asks the segmentation expert for masks of frames that carry none (issue 14)."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
from bus_messages import receive  # tests/support, on sys.path via conftest

from common import keys
from common.config import DeploymentConfig, TransportConfig
from common.messages import Health, InstanceLabel, RGBDFrame, SceneState
from common.rpc import NoWorkers, RpcTimeout
from common.rpc_messages import FrameMasks, SegmentReply
from common.transport import Bus, Publisher, open_session
from services.app.launcher import ServiceSpec, Stack
from services.fusion.segmentation import FusionSegmentationConfig, request_frame, segmented, with_masks


def _frame(width: int = 640, height: int = 480) -> RGBDFrame:
    K = np.array([[615.0, 0.0, 319.5], [0.0, 615.0, 239.5], [0.0, 0.0, 1.0]])
    color = np.arange(height * width * 3, dtype=np.uint32).reshape(height, width, 3).astype(np.uint8)
    depth = (1000 + np.arange(height * width) % 3000).reshape(height, width).astype(np.uint16)
    return RGBDFrame(K=K, width=width, height=height, color=color, depth=depth)


def test_a_frame_goes_to_the_expert_resized_with_its_intrinsics():
    frame = _frame()
    request = request_frame(frame, 160)
    assert request.color.shape == (120, 160, 3) and request.depth.shape == (120, 160)
    # nearest neighbour at a quarter: pixel (v, u) of the request is pixel (4v, 4u) of the frame
    assert np.array_equal(request.depth, frame.depth[::4, ::4])
    assert np.array_equal(request.color, frame.color[::4, ::4])
    # the pixel centres stay aligned: fx / 4, cx = (319.5 + 0.5) / 4 - 0.5
    assert np.allclose(request.K, [[153.75, 0.0, 79.5], [0.0, 153.75, 59.5], [0.0, 0.0, 1.0]])
    assert request_frame(frame, 0).depth.shape == (480, 640)  # 0: as captured
    assert request_frame(frame, 1280).depth.shape == (480, 640)  # never enlarged


def test_the_masks_come_back_at_the_frame_size():
    frame = _frame()
    small = np.zeros((120, 160), np.int32)
    small[30:60, 40:80] = 7
    label = InstanceLabel(label=7, category="chair", score=0.8, category_scores={"chair": 0.7, "sofa": 0.3})
    masked = with_masks(frame, FrameMasks(instance_mask=small, instances=[label]),
                        FusionSegmentationConfig(edge_erosion_px=0))
    assert masked.instance_mask.shape == (480, 640)
    assert np.count_nonzero(masked.instance_mask == 7) == 120 * 160  # 30 x 40 pixels, each 4 x 4
    assert masked.instance_mask[120:240, 160:320].min() == 7 and masked.labels == [label]
    assert frame.instance_mask is None  # the frame itself is left alone
    eroded = with_masks(frame, FrameMasks(instance_mask=small, instances=[label]),
                        FusionSegmentationConfig(edge_erosion_px=3))
    assert np.count_nonzero(eroded.instance_mask == 7) == (120 - 6) * (160 - 6)  # 3 px off every edge


def test_instances_under_the_minimum_score_are_dropped():
    small = np.zeros((120, 160), np.int32)
    small[10:20, 10:20], small[50:60, 50:60] = 1, 2
    labels = [InstanceLabel(label=1, category="lamp", score=0.3), InstanceLabel(label=2, category="bed", score=0.9)]
    masked = with_masks(_frame(), FrameMasks(instance_mask=small, instances=labels),
                        FusionSegmentationConfig(min_score=0.4))
    assert [label.label for label in masked.labels] == [2]
    assert set(np.unique(masked.instance_mask)) == {0, 2}


def _start_bus(stack: Stack):
    session = open_session(TransportConfig(connect=[stack.router.endpoint]))
    bus = Bus(session, "r1", "s1")
    bus.subscribe(keys.topic("r1", keys.FUSION_STATE), "state")
    bus.subscribe(keys.health("fusion", "r1-0"), "health")
    return session, bus


def _send_view(session, scan, iteration: int) -> int:
    """Publish view ``iteration``'s frames without their masks, then its ViewDone; returns the frame count."""
    frames = Publisher(session, keys.topic("r1", keys.RGBD), "r1", "s1", large=True)
    views = Publisher(session, keys.topic("r1", keys.VIEW), "r1", "s1")
    time.sleep(1.0)  # let the subscriptions propagate
    messages = [replace(m, instance_mask=None, labels=[]) for m in scan.messages(scan.views[iteration])]
    seqs = [frames.put(message) for message in messages]
    done = scan.view_done(iteration)
    done.first_seq, done.last_seq = seqs[0], seqs[-1]
    views.put(done)
    return len(messages)


def test_unmasked_frames_are_segmented_by_the_expert_pool(room_scans, tmp_path):
    """A real classical worker segments every frame; fusion finds the room's objects from its masks."""
    scan = room_scans(0)
    services = {"fusion": {"checkpoint_dir": str(tmp_path), "segmentation": {"preset": "classical", "width": 160}}}
    deployment = DeploymentConfig(robot="r1", scan="s1", services=services, health_period_s=0.3)
    with Stack(deployment, [ServiceSpec("segmentation", instance="w0"), ServiceSpec("fusion")]) as stack:
        session, bus = _start_bus(stack)
        sent = _send_view(session, scan, 0)
        state = receive(bus, "state", SceneState, lambda s: s.iteration == 0, timeout_s=60)
        health = receive(bus, "health", Health, lambda h: h.counters.get("views", 0) == 1, timeout_s=60)
        assert health.counters["segmented_frames"] == sent and health.counters["unsegmented_frames"] == 0
        assert len(state.objects) >= 2
        session.close()


def test_without_an_expert_frames_still_build_the_grid(room_scans, tmp_path):
    """No segmentation worker: each frame waits ``wait_for_workers_s``, then counts for the grid alone."""
    scan = room_scans(0)
    services = {"fusion": {"checkpoint_dir": str(tmp_path), "segmentation": {"wait_for_workers_s": 0.2},
                           "view_wait_s": 10.0}}
    deployment = DeploymentConfig(robot="r1", scan="s1", services=services, health_period_s=0.3)
    with Stack(deployment, [ServiceSpec("fusion")]) as stack:
        session, bus = _start_bus(stack)
        sent = _send_view(session, scan, 0)
        state = receive(bus, "state", SceneState, lambda s: s.iteration == 0, timeout_s=60)
        health = receive(bus, "health", Health, lambda h: h.counters.get("views", 0) == 1, timeout_s=60)
        assert health.counters["unsegmented_frames"] == sent and health.counters["frames"] == sent
        assert not state.objects and (state.grid.cells > 0).sum() > 100
        session.close()


class _FailingPool:
    """A segmentation pool whose first calls fail with ``failures`` (one per call, each after
    ``failing_s``), each leaving the pool with ``alive_after`` live workers, then answer with one
    chair; waiting for a worker brings one back at once."""

    timeout_s = 0.2
    """The pool's deadline of one call, seconds."""

    def __init__(self, failures: list[Exception], alive_after: bool = False, failing_s: float = 0.0):
        self.failures, self.alive_after, self.failing_s = list(failures), alive_after, failing_s
        self.calls, self.waits, self.alive = 0, 0, True

    def workers(self) -> list[str]:
        return ["w0"] if self.alive else []

    def wait_for_workers(self, count: int, timeout_s: float) -> bool:
        self.waits += 1
        self.alive = True
        return True

    def call(self, method: str, request, reply_type):
        self.calls += 1
        if self.failures:
            time.sleep(self.failing_s)
            self.alive = self.alive_after
            raise self.failures.pop(0)
        small = np.zeros((120, 160), np.int32)
        small[30:60, 40:80] = 1
        return SegmentReply(results=[FrameMasks(instance_mask=small,
                                                instances=[InstanceLabel(label=1, category="chair", score=0.9)])])


LOST = RpcTimeout("segmentation.segment failed after 2 attempt(s): w0 gave no reply after 0.01 s")


@pytest.mark.parametrize("failure", [NoWorkers("no live segmentation worker"), LOST])
def test_a_frame_whose_workers_drop_out_mid_call_is_segmented_once_one_is_back(failure):
    """A restarted router ends every query and liveliness token at once: the call fails with no
    worker left alive, and is made again once one is back instead of the frame going in without objects."""
    pool, made_again = _FailingPool([failure, failure]), []
    masked = segmented(_frame(), pool, FusionSegmentationConfig(wait_for_workers_s=5.0, edge_erosion_px=0),
                       lambda: made_again.append(1))
    assert pool.calls == 3 and pool.waits == 2 and len(made_again) == 2
    assert np.count_nonzero(masked.instance_mask == 1) == 120 * 160 and masked.labels[0].category == "chair"


def test_a_call_whose_queries_ended_before_the_liveliness_is_made_again_after_a_pause():
    """The queries end before the tokens drop (seen in the chaos suite's router restart): the call
    failed unanswered well before its deadline while the worker still looks alive; it is made
    again after ``retry_pause_s``, not at once and not never."""
    pool, made_again = _FailingPool([LOST, LOST], alive_after=True), []
    started = time.monotonic()
    masked = segmented(_frame(), pool, FusionSegmentationConfig(wait_for_workers_s=5.0, retry_pause_s=0.1),
                       lambda: made_again.append(1))
    assert pool.calls == 3 and pool.waits == 0 and len(made_again) == 2 and masked.labels
    assert 0.2 <= time.monotonic() - started < 1.0


def test_a_call_that_timed_out_on_a_live_worker_is_not_made_again():
    pool = _FailingPool([RpcTimeout("segmentation.segment: w0 unanswered")], alive_after=True,
                        failing_s=_FailingPool.timeout_s)
    with pytest.raises(RpcTimeout):
        segmented(_frame(), pool, FusionSegmentationConfig(wait_for_workers_s=5.0))
    assert pool.calls == 1


def test_a_frame_gives_up_on_workers_that_stay_away_after_its_wait():
    pool = _FailingPool([NoWorkers("no live segmentation worker")] * 10**4)
    pool.wait_for_workers = lambda count, timeout_s: time.sleep(timeout_s) or False
    started = time.monotonic()
    with pytest.raises(NoWorkers):
        segmented(_frame(), pool, FusionSegmentationConfig(wait_for_workers_s=0.2))
    assert time.monotonic() - started < 1.0 and pool.calls <= 3
