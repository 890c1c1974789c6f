"""Small services for the transport and launcher tests (imported by child processes)."""

from __future__ import annotations

import threading
import time

import numpy as np

from common import keys
from common.config import TransportConfig
from common.messages import NavGoal, NavStatus, RGBDFrame, RobotPose
from common.rpc_messages import Probe, ProbeReply
from common.runtime import Service, ServiceFatal
from common.transport import Publisher, SharedMemory, open_session


class PoolWorker(Service):
    """An expert worker serving only the built-in diagnostic probe."""

    name = "testpool"
    per_robot = False


class GoalEcho(Service):
    """A per-robot service answering every NavGoal with a 'reached' NavStatus."""

    name = "goalecho"

    def configure(self) -> None:
        self.status = self.publisher(keys.NAV_STATUS)
        self.subscribe(keys.NAV_GOAL, NavGoal, self.on_goal)

    def on_goal(self, goal: NavGoal) -> None:
        self.status.put(NavStatus(iteration=goal.iteration, state="reached", pose=goal.target))


def publish_goals(endpoint: str, count: int) -> None:
    """Child process of the pub/sub test: 20 goals then one full-size frame."""
    session = open_session(TransportConfig(connect=[endpoint]))
    goals = Publisher(session, keys.topic("r1", keys.NAV_GOAL), "r1", "s1")
    frames = Publisher(session, keys.topic("r1", keys.RGBD), "r1", "s1", large=True)
    time.sleep(1.0)  # let the subscriptions propagate
    for i in range(count):
        goals.put(NavGoal(iteration=i, target=RobotPose(i, -i, 0.5), path=np.full((3, 2), i, float)))
    rng = np.random.default_rng(1)
    frames.put(RGBDFrame(color=rng.integers(0, 255, (480, 640, 3), dtype=np.uint8),
                         depth=np.arange(480 * 640, dtype=np.uint16).reshape(480, 640)))
    time.sleep(1.0)
    session.close()


def publish_frames_from_shared_memory(endpoint: str, count: int, shared_memory_bytes: int) -> None:
    """Child process of the shared-memory test: ``count`` frames (frame i's depth is all i), each
    published from a pool of ``shared_memory_bytes`` (0: shared memory off)."""
    transport = TransportConfig(connect=[endpoint], shared_memory_bytes=shared_memory_bytes)
    session = open_session(transport)
    pool = SharedMemory.of(transport)
    frames = Publisher(session, keys.topic("r1", keys.RGBD), "r1", "s1", large=True, shared_memory=pool)
    time.sleep(1.0)  # let the subscription propagate
    for i in range(count):
        frames.put(RGBDFrame(color=np.zeros((480, 640, 3), np.uint8), depth=np.full((480, 640), i, np.uint16)))
    time.sleep(1.0)
    session.close()
    if pool is not None:
        pool.close()


class Latest(Service):
    """A per-robot service that answers queries on its state topic and records raw traffic."""

    name = "latest"

    def configure(self) -> None:
        self.seen: list[str] = []
        self.state: NavStatus | None = None
        self.serve_latest(keys.NAV_STATUS, lambda: self.state)
        self.subscribe_raw(keys.topic(self.robot, "**"), self.on_raw)

    def on_raw(self, key: str, payload: bytes) -> None:
        self.seen.append(key)
        self.state = NavStatus(iteration=len(self.seen), state="moving")


class BrokenConfigure(Service):
    """A per-robot service whose configure raises after declaring a worker pool (whose liveliness
    callback runs on a non-daemon zenoh-python thread: the case that used to hang at exit)."""

    name = "brokenconfigure"

    def configure(self) -> None:
        self.pool("nobody")
        raise ValueError("this service cannot be configured")


class FatalTimer(Service):
    """A per-robot service whose timer raises ServiceFatal once it is up."""

    name = "fataltimer"

    def configure(self) -> None:
        self.every(0.2, self.give_up)

    def give_up(self) -> None:
        raise ServiceFatal("the camera is gone")


class StopBlocks(Service):
    """A per-robot service whose stop never returns: the main thread blocks in the signal handler."""

    name = "stopblocks"

    def stop(self) -> None:
        super().stop()
        self.log.info("stop blocks")
        threading.Event().wait()


class WaitsOnExpert(Service):
    """A per-robot service whose timer calls the ``silent`` pool's probe with a long timeout."""

    name = "waitsonexpert"

    def configure(self) -> None:
        self.silent = self.pool("silent", timeout_s=120.0, attempts=1)
        self.every(0.2, self.call)

    def call(self) -> None:
        if self.silent.workers():
            self.log.info("calling the silent expert")
            self.silent.call("probe", Probe(), ProbeReply)
