"""Masks for the frames fusion integrates: the segmentation expert's, or the frame's own (issue 14).

A frame that arrives without an instance mask (a real camera's, the simulator's by default) is
sent to the ``segmentation`` worker pool before it is integrated, resized to ``width`` columns
(nearest neighbour, intrinsics scaled alike: the network's input is 160 x 120, and a quarter of
the pixels is a sixteenth of the bytes on the robot's link), and the returned label image is
resized back to the frame (nearest). Every frame is segmented, not key frames with masks carried
to the others by reprojection: the robot stands still for the few frames of a view, so each one
adds a view of the objects' edges that a reprojected mask could only repeat, and one 160 x 120
request costs the pool a few tens of milliseconds, which keeps fusion's rate above 15 frames/s
(``recompose bench segmentation``). A frame that already carries a mask (the simulator's
``oracle`` preset, a robot with its own segmenter) is integrated as it is.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace

import cv2
import numpy as np

from common.messages import RGBDFrame
from common.rpc import NoWorkers, RpcFailure, RpcTimeout, WorkerPool
from common.rpc_messages import FrameMasks, SegmentFrame, SegmentReply, SegmentRequest


@dataclass
class FusionSegmentationConfig:
    """How fusion gets masks for frames that carry none."""

    enabled: bool = True
    """Ask the segmentation expert for frames without a mask (False: integrate them unsegmented)."""
    preset: str = ""
    """The expert's preset ("" = its default: the trained network; "classical" is the ablation)."""
    width: int = 160
    """Frames go to the expert resized to this width, height in proportion (0 = as captured)."""
    timeout_s: float = 10.0
    """Deadline of one request, all attempts together, seconds."""
    attempts: int = 2
    """Workers tried per request."""
    min_score: float = 0.4
    """Instances the expert scores lower are ignored (on 200 development frames of training rooms this
    kept 93 % of the network's true instances, IoU >= 0.5, and dropped 65 % of its false ones)."""
    edge_erosion_px: int = 3
    """Each returned mask loses the pixels within this many pixels of its edge at the frame's size, where
    a mask resized from the expert's resolution bleeds onto the background (0 = none)."""
    in_flight: int = 2
    """Frames being segmented at once ahead of their integration (integration keeps their order)."""
    wait_for_workers_s: float = 30.0
    """With no worker alive, how long a frame waits for one to come up before it is integrated
    unsegmented (the expert may start after fusion); also how long a call that lost its workers is
    made again, seconds."""
    retry_pause_s: float = 0.5
    """A call that lost its workers while one still looks alive (its liveliness token not dropped
    yet, or no route to it yet: a router restarting) is made again after this pause, seconds."""

    def __post_init__(self) -> None:
        if (self.width < 0 or self.timeout_s <= 0 or min(self.attempts, self.in_flight) < 1 or self.wait_for_workers_s < 0
                or self.retry_pause_s < 0 or self.edge_erosion_px < 0 or not 0 <= self.min_score <= 1):
            raise ValueError("fusion.segmentation: width, wait, retry pause, edge_erosion_px >= 0, timeout > 0, attempts and "
                             "in_flight >= 1, min_score in [0, 1] expected")


def request_frame(frame: RGBDFrame, width: int) -> SegmentFrame:
    """The frame as the expert gets it: resized (nearest) to ``width`` columns when that is smaller."""
    return resized_frame(SegmentFrame(K=np.asarray(frame.K, dtype=np.float64), T_world_cam=np.asarray(frame.T_world_cam),
                                      color=np.asarray(frame.color), depth=np.asarray(frame.depth),
                                      depth_scale=frame.depth_scale), width)


def resized_frame(frame: SegmentFrame, width: int) -> SegmentFrame:
    """``frame`` resized (nearest) to ``width`` columns, height in proportion, its intrinsics scaled
    with the pixel centres kept aligned; unchanged unless ``width`` is smaller than the frame's."""
    height_in, width_in = np.asarray(frame.depth).shape
    if not 0 < width < width_in:
        return frame
    height = max(1, round(height_in * width / width_in))
    sx, sy = width / width_in, height / height_in
    K = np.asarray(frame.K, dtype=np.float64).copy()
    K[0, 0], K[0, 1], K[0, 2] = K[0, 0] * sx, K[0, 1] * sx, (K[0, 2] + 0.5) * sx - 0.5
    K[1, 1], K[1, 2] = K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5
    return SegmentFrame(K=K, T_world_cam=frame.T_world_cam, depth_scale=frame.depth_scale,
                        color=cv2.resize(np.asarray(frame.color), (width, height), interpolation=cv2.INTER_NEAREST),
                        depth=cv2.resize(np.asarray(frame.depth), (width, height), interpolation=cv2.INTER_NEAREST))


def with_masks(frame: RGBDFrame, masks: FrameMasks, config: FusionSegmentationConfig) -> RGBDFrame:
    """``frame`` carrying the expert's masks: instances under ``min_score`` dropped, the label image
    resized (nearest) to the frame's size and each mask's edge eroded by ``edge_erosion_px``."""
    kept = [label for label in masks.instances if label.score >= config.min_score]
    small = np.asarray(masks.instance_mask, dtype=np.int32)
    small = np.where(np.isin(small, [label.label for label in kept]), small, 0).astype(np.int32)
    mask = small
    if mask.shape != (frame.height, frame.width):
        mask = cv2.resize(small, (frame.width, frame.height), interpolation=cv2.INTER_NEAREST)
    return replace(frame, instance_mask=erode_labels(mask, config.edge_erosion_px), labels=kept)


def erode_labels(mask: np.ndarray, radius_px: int) -> np.ndarray:
    """Each label's region eroded by ``radius_px``: a pixel keeps its label only when its whole
    (2r + 1)-square neighbourhood carries it (the image border does not erode)."""
    if radius_px == 0 or not mask.any():
        return mask
    if mask.min() < 0 or mask.max() > np.iinfo(np.uint16).max:
        raise ValueError(f"mask: expected labels in 0..65535, got {mask.min()}..{mask.max()}")
    kernel = np.ones((2 * radius_px + 1, 2 * radius_px + 1), np.uint8)
    labels = mask.astype(np.uint16)
    uniform = cv2.erode(labels, kernel, borderType=cv2.BORDER_REPLICATE) == cv2.dilate(
        labels, kernel, borderType=cv2.BORDER_REPLICATE)
    return np.where(uniform, mask, 0).astype(np.int32)


def segmented(frame: RGBDFrame, pool: WorkerPool, config: FusionSegmentationConfig,
              made_again: Callable[[], None] = lambda: None) -> RGBDFrame:
    """``frame`` with the pool's masks; a frame that carries a mask comes back as it is.

    With no worker alive the frame waits up to ``wait_for_workers_s`` for one to come up — also
    when the call lost its workers (a restarted router ends every query and liveliness token at
    once; the queries may end before the tokens do): failed with no worker left alive, or with
    every attempt ended unanswered before the pool's deadline, the call is made again once a worker
    is back, or after ``retry_pause_s`` while one still looks alive (``made_again()`` is called each
    time), until ``wait_for_workers_s`` has passed. So a frame is integrated without objects only
    when no worker answered within the wait. A call that timed out on a live worker or that the
    worker refused is not made again. Raises :class:`common.rpc.RpcFailure`."""
    if frame.instance_mask is not None:
        return frame
    request = SegmentRequest(frames=[request_frame(frame, config.width)], preset=config.preset)
    deadline = time.monotonic() + config.wait_for_workers_s
    while True:
        if not pool.workers():
            pool.wait_for_workers(1, max(0.0, deadline - time.monotonic()))
        called = time.monotonic()
        try:
            reply = pool.call("segment", request, SegmentReply)
        except (NoWorkers, RpcTimeout) as exc:
            lost = isinstance(exc, NoWorkers) or not pool.workers() or time.monotonic() - called < pool.timeout_s
            if not lost or time.monotonic() >= deadline:
                raise
            made_again()
            if pool.workers():  # not yet seen to drop out, or not reachable yet
                time.sleep(min(config.retry_pause_s, max(0.0, deadline - time.monotonic())))
        else:
            return with_masks(frame, reply.results[0], config)


class SegmentingQueue:
    """Frames in arrival order, each without masks sent to the pool as it comes: up to
    ``in_flight`` requests run at once (in threads) while the caller integrates earlier frames,
    so the expert's latency overlaps fusion's own work; frames come out in the order they went in."""

    def __init__(self, pool: WorkerPool | None, config: FusionSegmentationConfig):
        self.pool, self.config = pool, config
        self._threads = ThreadPoolExecutor(config.in_flight, thread_name_prefix="segment")
        self._queue: deque[tuple[RGBDFrame, Future | None]] = deque()
        self._lock = threading.Lock()
        self.calls_made_again = 0
        """Calls made again after their workers dropped out (see :func:`segmented`), all frames together."""

    def __len__(self) -> int:
        return len(self._queue)

    def _segment(self, frame: RGBDFrame) -> tuple[RGBDFrame, RpcFailure | None]:
        try:
            return segmented(frame, self.pool, self.config, self._made_again), None
        except RpcFailure as exc:
            return frame, exc

    def _made_again(self) -> None:
        with self._lock:  # the request threads count together
            self.calls_made_again += 1

    def put(self, frame: RGBDFrame) -> None:
        """Queue a frame, asking for its masks when it has none (and there is a pool)."""
        needs_masks = frame.instance_mask is None and self.pool is not None
        self._queue.append((frame, self._threads.submit(self._segment, frame) if needs_masks else None))

    def take(self, wait: bool) -> Iterator[tuple[RGBDFrame, RpcFailure | None, bool]]:
        """(frame, failure or None, whether it was sent for masks) of the frames whose turn has come:
        those at the head whose masks are in, every frame when ``wait`` (waiting for the masks), and
        always enough that no more than ``in_flight`` stay queued."""
        while self._queue:
            frame, request = self._queue[0]
            if not (wait or request is None or request.done() or len(self._queue) > self.config.in_flight):
                return
            self._queue.popleft()
            if request is None:
                yield frame, None, False
            else:
                yield *request.result(), True

    def close(self) -> None:
        """Stop the threads (after the queue was taken)."""
        self._threads.shutdown()
