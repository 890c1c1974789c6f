"""``recompose bench soak``: RGB-D frames at 30 Hz for ten minutes through the router, none lost.

The transport benchmark's setting (a publisher and a subscriber process, 640x480 frames from
shared memory, an embedded router in this process), held for ``DURATION_S`` (``--quick``: 30 s):
frames lost must be 0, the latency must not creep up, nor the subscriber's or the router's memory.
"""

from __future__ import annotations

import numpy as np
import psutil

from services.app.bench.transport import ROBOT, streams
from services.app.launcher import EmbeddedRouter

RATE_HZ = 30.0
DURATION_S = 600.0
QUICK_DURATION_S = 30.0


def run(quick: bool = False) -> dict[str, float | int]:
    """Stream for the soak's duration and return what arrived and how late."""
    duration_s = QUICK_DURATION_S if quick else DURATION_S
    count = int(duration_s * RATE_HZ)
    router = EmbeddedRouter()
    router_rss = psutil.Process().memory_info().rss
    try:
        stream = streams(router.endpoint, count, RATE_HZ)[ROBOT]
    finally:
        router_growth_mb = (psutil.Process().memory_info().rss - router_rss) / 2**20
        router.close()
    latencies = stream.latencies_ms
    tenth = max(1, len(latencies) // 10)
    return {
        "duration_s": duration_s, "frames_sent": stream.sent, "frames_received": stream.received,
        "frames_lost": stream.lost, "frames_shared_memory": stream.shared, "frames_per_s": stream.fps,
        "frame_latency_ms_p50": float(np.percentile(latencies, 50)),
        "frame_latency_ms_p99": float(np.percentile(latencies, 99)),
        "frame_latency_ms_max": float(latencies.max()),
        "frame_latency_ms_p50_first_tenth": float(np.percentile(latencies[:tenth], 50)),
        "frame_latency_ms_p50_last_tenth": float(np.percentile(latencies[-tenth:], 50)),
        "subscriber_rss_growth_mb": stream.rss_growth_mb, "router_process_rss_growth_mb": router_growth_mb,
    }
