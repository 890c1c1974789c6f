"""``recompose bench segmentation``: speed, memory and held-out accuracy of the segmentation expert (issue 14).

Frames for the timings are rendered by :class:`sim.simulator.Simulator` (raycast renderer) at the
camera's 640x480 in the first generated test-split room, at random free robot poses; each timed
request carries one frame (what fusion sends per integrated frame), served in process by a
:class:`services.segmentation.worker.SegmentationWorker` with the default config (so the worker
resizes each frame to the network's input). Figures:

- ``segmentation_fps``: frames per second of one worker on the ``learned`` preset fed 640x480
  frames, over at least 50 frames after a warm-up; ``segmentation_fps_160x120`` the same fed frames
  already at 160x120 (no resize); ``classical_fps`` and ``classical_fps_160x120`` the classical
  preset's;
- ``worker_peak_mb``: the peak resident memory (``VmHWM``) of a real ``recompose run segmentation``
  process after it served requests over Zenoh on the default preset (``worker_peak_mb_preset``);
- ``mask_ap50``, ``mask_ap50_agnostic``, ``mask_miou`` (the learned preset) and ``classical_ap50``,
  ``classical_ap50_agnostic``, ``classical_miou`` on held-out frames
  (:func:`services.segmentation.training.evaluate.evaluate_segmenter`): a ``segmentation`` dataset of
  test-split rooms and models, ``--held-out DIR`` or ``$RECOMPOSE_DATA/segmentation_test``, built
  there with seed 1 when missing;
- ``fusion_fps_with_segmentation``: fusion's frames per second on a replayed stream of 640x480
  frames without masks, each segmented by a real worker over Zenoh before it is integrated
  (:func:`fusion_fps_with_segmentation`), and ``fusion_segment_ms`` the segmentation round trip.

Without installed weights the learned figures are left out and ``learned`` says why.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from common.paths import datasets_dir
from common.rpc_messages import SegmentFrame, SegmentReply, SegmentRequest
from services.fusion.segmentation import resized_frame
from services.segmentation.instances import Instances
from services.segmentation.presets import PRESETS
from services.segmentation.worker import SegmentationConfig, SegmentationWorker

HELD_OUT_SEED = 1
"""Seed of the held-out dataset (training sets use seed 0)."""
TIMED_FRAMES = 50
"""Frames timed per figure (after one warm-up request)."""
RENDERED_FRAMES = 5
"""Distinct rendered frames the timed requests cycle through."""


def rendered_frames(count: int) -> list[SegmentFrame]:
    """``count`` 640x480 frames of the first generated test-split room, from random free poses."""
    from common.catalog import Catalog, CatalogNotFound
    from services.app.bench.sim import _free_poses
    from sim.catalog import ensure_catalog
    from sim.rooms import generate_room
    from sim.simulator import SimConfig, Simulator

    try:
        catalog = Catalog.load()
    except CatalogNotFound:
        catalog = ensure_catalog()
    frames = []
    with Simulator(generate_room(0, catalog), catalog, SimConfig(renderer="raycast")) as sim:
        for pose in _free_poses(sim, count, np.random.default_rng(0)):
            sim.set_robot_pose(pose)
            frame = sim.render()
            frames.append(SegmentFrame(K=frame.K, T_world_cam=frame.T_world_cam, color=frame.color, depth=frame.depth,
                                       depth_scale=frame.depth_scale))
    return frames


def frames_per_s(worker: SegmentationWorker, preset: str, frames: list[SegmentFrame], count: int) -> float:
    """Frames per second of one-frame requests cycling through ``frames``, after one warm-up request."""
    worker.segment(SegmentRequest(frames=[frames[0]], preset=preset))
    started = time.perf_counter()
    for index in range(count):
        worker.segment(SegmentRequest(frames=[frames[index % len(frames)]], preset=preset))
    return count / (time.perf_counter() - started)


def held_out_frames(root: Path, n: int) -> tuple[Any, list[SegmentFrame]]:
    """(training.data.Frames with the truth, the same frames as requests carry them) of the first
    ``n`` frames of the held-out dataset at ``root``, built there when it has fewer."""
    from sim.datasets.shards import completed_samples, iter_shards

    if completed_samples(root) < n:
        from common.catalog import Catalog, CatalogNotFound
        from sim.catalog import ensure_catalog
        from sim.datasets.build import build_dataset

        try:
            catalog = Catalog.load()
        except CatalogNotFound:
            catalog = ensure_catalog()
        build_dataset("segmentation", root, n, catalog=catalog, seed=HELD_OUT_SEED, split="test", progress=False)
    from services.segmentation.training.data import load_frames

    truth = load_frames(root, limit=n)
    requests: list[SegmentFrame] = []
    for shard in iter_shards(root):
        for i in range(len(shard["color"])):
            requests.append(SegmentFrame(K=shard["K"][i].astype(np.float64), T_world_cam=shard["T_world_cam"][i].astype(np.float64),
                                         color=shard["color"][i], depth=shard["depth"][i].astype(np.uint16),
                                         depth_scale=0.001))
        if len(requests) >= len(truth):
            break
    return truth, requests[:len(truth)]


def accuracy(worker: SegmentationWorker, preset: str, truth: Any, requests: list[SegmentFrame]) -> dict[str, float]:
    """ap50, ap50_agnostic and miou of ``preset`` over the held-out frames."""
    from services.segmentation.training.evaluate import evaluate_segmenter

    _, segmenter = worker.implementation(preset)

    def segment(index: int) -> Instances:
        return segmenter.segment(requests[index])

    figures = evaluate_segmenter(truth, segment)
    return {key: float(figures[key]) for key in ("ap50", "ap50_agnostic", "miou")}


def worker_peak_mb(frames: list[SegmentFrame], requests: int) -> tuple[float, str]:
    """(peak resident MiB, preset) of a real segmentation worker process after ``requests`` requests over Zenoh."""
    from common.config import DeploymentConfig, TransportConfig
    from common.rpc import WorkerPool
    from common.transport import open_session
    from services.app.launcher import ServiceSpec, Stack

    with Stack(DeploymentConfig(robot="bench", scan="bench"), [ServiceSpec("segmentation")], restart=False) as stack:
        session = open_session(TransportConfig(connect=[stack.router.endpoint]))
        pool = WorkerPool(session, "segmentation", robot="bench", scan="bench", timeout_s=120)
        try:
            if not pool.wait_for_workers(1, timeout_s=60):
                raise RuntimeError("the segmentation worker did not come up")
            preset = ""
            for index in range(requests):
                preset = pool.call("segment", SegmentRequest(frames=[frames[index % len(frames)]]), SegmentReply).implementation
            (pid,) = stack.pids().values()
            status = Path(f"/proc/{pid}/status").read_text()
        finally:
            pool.close()
            session.close()
    peak_kb = next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmHWM:"))
    return peak_kb / 1024, preset


def fusion_fps_with_segmentation(quick: bool) -> dict[str, float | int | str]:
    """Fusion's frame rate with the segmentation pool in the loop, on a replayed frame stream.

    The frames of the fusion benchmark's speed room (``services.app.bench.fusion``: 640x480, 8
    headings per free position) are pre-rendered without their masks and encoded as capture
    publishes them; each is then decoded, sent to a real ``recompose run segmentation`` worker over
    Zenoh as fusion sends it (:func:`services.fusion.segmentation.segmented`: 160 columns, the
    default preset) and integrated in order, with ``in_flight`` requests overlapping the integration
    of earlier frames as the fusion service does (:class:`services.fusion.segmentation.SegmentingQueue`).
    ``fusion_segment_ms`` is the mean round trip of one segmentation request alone.
    """
    from common.codec import decode, encode
    from common.config import DeploymentConfig, TransportConfig
    from common.messages import RGBDFrame
    from common.rpc import WorkerPool
    from common.transport import open_session
    from services.app.bench.fusion import SPEED_ROOM_OBJECTS, SPEED_SPACING_M, _room, _views
    from services.app.launcher import ServiceSpec, Stack
    from services.fusion.scene import FusionConfig, SceneFusion
    from services.fusion.segmentation import FusionSegmentationConfig, SegmentingQueue, segmented
    from sim.catalog import ensure_catalog
    from sim.simulator import SimConfig, Simulator

    catalog = ensure_catalog(progress=False)
    _, spec = _room(catalog, lambda s: len(s.objects) == SPEED_ROOM_OBJECTS)
    with Simulator(spec, catalog, SimConfig(renderer="raycast")) as sim:
        views = list(_views(sim, SPEED_SPACING_M))[:2 if quick else 6]
    payloads = [encode(replace(message, instance_mask=None, labels=[])) for _, messages in views for message in messages]
    fusion, config = SceneFusion(FusionConfig(checkpoint=False)), FusionSegmentationConfig()
    with Stack(DeploymentConfig(robot="bench", scan="bench"), [ServiceSpec("segmentation")], restart=False) as stack:
        session = open_session(TransportConfig(connect=[stack.router.endpoint]))
        pool = WorkerPool(session, "segmentation", robot="bench", scan="bench", timeout_s=60)
        try:
            if not pool.wait_for_workers(1, timeout_s=60):
                raise RuntimeError("the segmentation worker did not come up")
            fusion.integrate(segmented(decode(payloads[0], RGBDFrame), pool, config))  # warm-up
            frames = SegmentingQueue(pool, config)
            started = time.perf_counter()
            for payload in payloads:
                frames.put(decode(payload, RGBDFrame))
                for frame, _, _ in frames.take(wait=False):
                    fusion.integrate(frame)
            for frame, _, _ in frames.take(wait=True):
                fusion.integrate(frame)
            elapsed = time.perf_counter() - started
            frames.close()
            single_started = time.perf_counter()
            for payload in payloads[:10]:
                segmented(decode(payload, RGBDFrame), pool, config)
            segment_s = (time.perf_counter() - single_started) / 10
        finally:
            pool.close()
            session.close()
    return {"fusion_fps_with_segmentation": round(len(payloads) / elapsed, 2),
            "fusion_segment_ms": round(1e3 * segment_s, 1), "fusion_stream_frames": len(payloads),
            "fusion_segment_in_flight": config.in_flight}


def run(quick: bool = False, held_out: Path | str | None = None) -> dict[str, float | int | str]:
    """Time, measure and score the segmentation presets; see the module docstring."""
    config = SegmentationConfig()
    worker = SegmentationWorker(config)
    count = 10 if quick else TIMED_FRAMES
    camera = rendered_frames(RENDERED_FRAMES)
    small = [resized_frame(frame, 160) for frame in camera]
    figures: dict[str, float | int | str] = {"torch_threads": config.torch_threads, "timed_frames": count}
    learned = PRESETS["learned"].available(config)
    if not learned:
        figures["learned"] = f"absent: {PRESETS['learned'].why_not(config)}"
    for preset, prefix in (("learned", "segmentation"), ("classical", "classical")):
        if preset == "learned" and not learned:
            continue
        figures[f"{prefix}_fps"] = round(frames_per_s(worker, preset, camera, count), 2)
        figures[f"{prefix}_fps_160x120"] = round(frames_per_s(worker, preset, small, count), 2)
    peak, preset = worker_peak_mb(camera, 5 if quick else 20)
    figures.update(worker_peak_mb=round(peak, 1), worker_peak_mb_preset=preset)
    root = Path(held_out) if held_out else datasets_dir() / "segmentation_test"
    truth, requests = held_out_frames(root, 32 if quick else 256)
    figures.update(held_out=str(root), held_out_frames=len(requests))
    for preset, prefix in (("learned", "mask"), ("classical", "classical")):
        if preset == "learned" and not learned:
            continue
        figures.update({f"{prefix}_{key}": round(value, 4)
                        for key, value in accuracy(worker, preset, truth, requests).items()})
    figures.update(fusion_fps_with_segmentation(quick))
    return figures
