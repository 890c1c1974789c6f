"""Chaos: the issue's amplification and loose-value payloads fed into a real scan (issue 20).

A plain Zenoh client on the demo's router (the watch's own session, as any peer on the
``--listen`` endpoint would be) publishes, after NavGoal k - 1, each payload of :func:`payloads` on
the topic it aims at: a NavGoal with a 4M-entry unknown key, a Recomposition holding 500k runner-up
candidates, loose values (a bool version, a 2⁶⁴−1 iteration, a 1e300 stamp, a target at 1e308),
a frame whose size contradicts its arrays, and a ScanDone that would end the scan. Every one must
be rejected — the receiving services alive, not restarted, their rejections counted — with the
scan ending as an undisturbed one does. Measured: the codec's rejection time and allocation for
each payload (the work each receiving service does on it), and the memory growth of capture
(nav/goal), fusion (sensor/rgbd) and the recorder (every topic): their peak RSS over the scan
against the highest of the undisturbed scans' (a service's RSS grows during a scan anyway: the
recorder's by ~100 MB, so its growth across the volley alone says little), with the growth across
the volley window beside it.
"""

from __future__ import annotations

import contextlib
import time
import tracemalloc

import msgpack
import numpy as np
import psutil
import pytest
import zenoh
from chaos_harness import (
    FAULT_AT_VIEW,
    ROBOT,
    Fault,
    Scene,
    assert_scan_completed,
    counted,
    on,
    recovered,
    run_scan,
    service_pid,
)

from common import keys
from common.codec import MessageError, decode, encode
from common.messages import Candidate, NavGoal, PlacedObject, Recomposition, RGBDFrame, RobotPose, ScanDone

REJECT_MS, GROWTH_MB = 100.0, 50.0
"""The issue's bounds: rejected within 100 ms, with less than 50 MB of memory growth."""
RECEIVERS = ("capture", "fusion", "recorder")


def _fields(msg, scan: str) -> dict:
    return msgpack.unpackb(encode(msg.stamped(ROBOT, scan, 10**6)), raw=False)


def _pack(fields: dict) -> bytes:
    return msgpack.packb(fields, use_bin_type=True)


def payloads(scan: str) -> list[tuple[str, str, type, bytes]]:
    """(name, topic, type, payload) of each bad payload; all but the one bad part are valid."""
    goal = _fields(NavGoal(iteration=0, target=RobotPose(1.0, 1.0, 0.0), path=np.zeros((1, 2))), scan)
    placed = PlacedObject(candidates=[Candidate(cad_id="chair-0", score=0.5)])
    placed.obb.extents = np.ones(3)
    placed.scale = np.ones(3)
    recomposition = _fields(Recomposition(iteration=0, objects=[placed]), scan)
    frame = _fields(RGBDFrame(K=np.eye(3), width=8, height=6, T_world_cam=np.eye(4),
                              color=np.zeros((6, 8, 3), np.uint8), depth=np.zeros((6, 8), np.uint16)), scan)
    done = _fields(ScanDone(iterations=1, reason="injected"), scan)
    for valid, msg_type in ((goal, NavGoal), (recomposition, Recomposition), (frame, RGBDFrame), (done, ScanDone)):
        decode(_pack(valid), msg_type)  # the bad payloads below differ from a valid one in one part only
    amplified_goal = {**goal, "junk": [[]] * 4_000_000}
    many = {**recomposition, "objects": [{**recomposition["objects"][0],
                                          "candidates": recomposition["objects"][0]["candidates"] * 500_000}]}
    return [
        ("NavGoal + unknown key of 4M empty arrays", keys.NAV_GOAL, NavGoal, _pack(amplified_goal)),
        ("Recomposition with 500k candidates", keys.RECOMPOSITION, Recomposition, _pack(many)),
        ("NavGoal version True", keys.NAV_GOAL, NavGoal, _pack({**goal, "version": True})),
        ("NavGoal iteration 2^64-1", keys.NAV_GOAL, NavGoal, _pack({**goal, "iteration": 2**64 - 1})),
        ("NavGoal stamp 1e300", keys.NAV_GOAL, NavGoal, _pack({**goal, "stamp": 1e300})),
        ("NavGoal target at 1e308", keys.NAV_GOAL, NavGoal,
         _pack({**goal, "target": {**goal["target"], "x": 1e308}})),
        ("RGBDFrame width against its arrays", keys.RGBD, RGBDFrame, _pack({**frame, "width": 640})),
        ("ScanDone iterations 2^64-1", keys.SCAN_DONE, ScanDone, _pack({**done, "iterations": 2**64 - 1})),
    ]


def codec_cost(payload: bytes, msg_type: type) -> tuple[float, float]:
    """(milliseconds, peak MB allocated) of the decoder rejecting ``payload``, the best of three."""
    times, peaks = [], []
    for _ in range(3):
        tracemalloc.start()
        started = time.perf_counter()
        with pytest.raises(MessageError):
            decode(payload, msg_type)
        times.append((time.perf_counter() - started) * 1e3)
        peaks.append(tracemalloc.get_traced_memory()[1] / 2**20)
        tracemalloc.stop()
    return min(times), min(peaks)


def volley(figures: dict) -> Fault:
    """After goal k: publish every payload, then watch the receivers' RSS for 3 s."""

    def feed(scene: Scene) -> None:
        pids = {name: service_pid(name) for name in RECEIVERS}
        before = {name: psutil.Process(pid).memory_info().rss for name, pid in pids.items()}
        peak = dict(before)
        for name, topic, _, payload in payloads(scene.scan):
            # BLOCK: a large payload put with DROP (the default) is lost in the sender's own queue,
            # with what follows it; the services must see every one
            scene.session.put(keys.topic(ROBOT, topic), payload, congestion_control=zenoh.CongestionControl.BLOCK)
            figures["sent"].append((name, topic, len(payload)))
            time.sleep(0.2)  # one at a time: capture's goal inbox holds four
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            for name, pid in pids.items():
                with contextlib.suppress(psutil.NoSuchProcess):  # the scan may end meanwhile
                    peak[name] = max(peak[name], psutil.Process(pid).memory_info().rss)
            time.sleep(0.05)
        figures["pids"] = pids
        figures["rss_growth_mb"] = {name: round((peak[name] - before[name]) / 2**20, 1) for name in RECEIVERS}

    return Fault("amplification and loose-value payloads", on("goal", FAULT_AT_VIEW - 1), feed)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_amplification_payloads_are_rejected_during_a_scan(tiny_catalog, tmp_path, baselines, fault_table):
    costs = {name: codec_cost(payload, msg_type) for name, _, msg_type, payload in payloads("scan")}
    figures: dict = {"sent": []}
    fault = volley(figures)
    result = run_scan(tiny_catalog, tmp_path / "fed", fault)
    assert_scan_completed(result)
    assert result.report["restarts"] == {}
    baselines.assert_within_spread(result)
    sent = figures["sent"]
    topics = {name: topic for name, topic, _ in sent}
    expected = {"capture": sum(t == keys.NAV_GOAL for t in topics.values()),
                "fusion": sum(t == keys.RGBD for t in topics.values()), "recorder": len(sent)}
    for service, count in expected.items():
        assert recovered(result.report, service, "rejected") >= count, (service, result.report["recovered"])
    slowest = max(ms for ms, _ in costs.values())
    assert slowest < REJECT_MS, costs
    assert max(mb for _, mb in costs.values()) < GROWTH_MB, costs
    undisturbed = {name: max(scan.report["peak_rss_mb"][name] for scan in baselines.scans) for name in RECEIVERS}
    growth = {name: round(result.report["peak_rss_mb"][name] - undisturbed[name], 1) for name in RECEIVERS}
    assert max(growth.values()) < GROWTH_MB, (growth, figures["rss_growth_mb"])
    fault_table.add("amplification", fault.name, "the bounded decoder rejects each before building it; services "
                    f"log and count it ({counted(result.report)})", result, baselines,
                    reject_ms={name: round(ms, 2) for name, (ms, _) in costs.items()},
                    codec_peak_mb={name: round(mb, 2) for name, (_, mb) in costs.items()},
                    payload_mb={name: round(size / 2**20, 2) for name, _, size in sent},
                    peak_rss_growth_mb=growth, volley_window_rss_growth_mb=figures["rss_growth_mb"])
