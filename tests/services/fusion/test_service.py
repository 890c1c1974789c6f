"""The fusion service over Zenoh: frames + ViewDone in, SceneState out; SIGKILL and restore."""

from __future__ import annotations

import time
from contextlib import contextmanager

import numpy as np
from bus_messages import receive  # tests/support, on sys.path via conftest

from common import keys
from common.codec import decode, encode
from common.config import DeploymentConfig, TransportConfig
from common.messages import Health, SceneState
from common.transport import Bus, Publisher, open_session
from services.app.launcher import ServiceSpec, Stack
from services.fusion.localisation import LocalisationConfig
from services.fusion.scene import FusionConfig, SceneFusion


@contextmanager
def _fusion_on_bus(tmp_path, restart: bool):
    """A fusion service (no registration: these tests compare bytes across processes) under a launcher,
    with a client publishing frames and views and subscribed to its states and health:
    (stack, session, bus, frames publisher, views publisher)."""
    services = {"fusion": {"checkpoint_dir": str(tmp_path), "localisation": {"enabled": False}}}
    deployment = DeploymentConfig(robot="r1", scan="s1", services=services, health_period_s=0.3)
    with Stack(deployment, [ServiceSpec("fusion")], restart=restart) as stack:
        session = open_session(TransportConfig(connect=[stack.router.endpoint]))
        bus = Bus(session, "r1", "s1")
        bus.subscribe(keys.topic("r1", keys.FUSION_STATE), "state")
        bus.subscribe(keys.health("fusion", "r1-0"), "health")
        frames = Publisher(session, keys.topic("r1", keys.RGBD), "r1", "s1", large=True)
        views = Publisher(session, keys.topic("r1", keys.VIEW), "r1", "s1")
        time.sleep(1.0)  # let the subscriptions propagate
        yield stack, session, bus, frames, views


def _latest(session, robot: str, timeout_s: float = 30.0) -> SceneState:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        replies = [r for r in session.get(keys.topic(robot, keys.FUSION_STATE), timeout=2) if r.ok is not None]
        if replies:
            return decode(replies[0].ok.payload.to_bytes(), SceneState)
        time.sleep(0.2)
    raise AssertionError("fusion never answered the latest-state query")


def _body(state: SceneState) -> bytes:
    """The encoded state without its header (stamp and sequence differ per publication)."""
    state.stamped("r1", "s1", 0)
    state.header.stamp = 0.0
    return encode(state)


def test_frames_and_views_over_zenoh_give_scene_states_that_survive_sigkill(room_scans, tmp_path):
    scan = room_scans(0)
    # without registration: this compares bytes across two processes, which the registration's
    # floating-point work does not promise; its restore is checked bit for bit in test_checkpoint.py
    with _fusion_on_bus(tmp_path, restart=True) as (stack, session, bus, frames, views):

        def send_view(iteration: int, spoil_one: bool = False) -> None:
            messages = scan.messages(scan.views[iteration])
            if spoil_one:
                bad = scan.messages(scan.views[iteration])[0]
                bad.depth = np.zeros_like(bad.depth)
                frames.put(bad)
            seqs = [frames.put(message) for message in messages]
            done = scan.view_done(iteration)
            done.first_seq, done.last_seq = seqs[0], seqs[-1]
            views.put(done)

        send_view(0, spoil_one=True)
        first = receive(bus, "state", SceneState, lambda s: s.iteration == 0)
        assert first.objects and (first.grid.cells > 0).sum() > 100 and len(first.layout.floor) >= 4
        health = receive(bus, "health", Health, lambda h: h.counters.get("views", 0) == 1)
        assert health.counters["rejected_frames"] == 1 and health.counters["frames"] == 8
        assert (tmp_path / "r1" / "s1" / "fusion.ckpt").is_file()

        killed = stack.processes["fusion"]
        killed.kill()  # SIGKILL: no chance to save anything on the way out
        deadline = time.monotonic() + 30
        while stack.processes["fusion"] is killed and time.monotonic() < deadline:
            time.sleep(0.1)
        assert stack.restarts.get("fusion") == 1
        restored = _latest(session, "r1")
        assert _body(restored) == _body(first)
        announced = receive(bus, "state", SceneState, lambda s: True)  # published unasked, once restored
        assert _body(announced) == _body(first)

        send_view(1)
        second = receive(bus, "state", SceneState, lambda s: s.iteration == 1)
        bus.close()

    reference = SceneFusion(FusionConfig(localisation=LocalisationConfig(enabled=False)))
    for iteration in range(2):
        for message in scan.messages(scan.views[iteration]):
            reference.integrate(message)
        expected = reference.finish_view(scan.view_done(iteration))
    assert _body(second) == _body(expected)  # the restarted service continued exactly


def test_sigterm_checkpoints_the_frames_that_came_since_the_last_view(room_scans, tmp_path):
    scan = room_scans(0)
    deployment = DeploymentConfig(robot="r1", scan="s1", health_period_s=0.3,
                                  services={"fusion": {"checkpoint_dir": str(tmp_path)}})
    with Stack(deployment, [ServiceSpec("fusion")], restart=False) as stack:
        session = open_session(TransportConfig(connect=[stack.router.endpoint]))
        bus = Bus(session, "r1", "s1")
        bus.subscribe(keys.health("fusion", "r1-0"), "health")
        frames = Publisher(session, keys.topic("r1", keys.RGBD), "r1", "s1", large=True)
        time.sleep(1.0)  # let the subscriptions propagate
        for message in scan.messages(scan.views[0]):  # a view's frames, and no ViewDone yet
            frames.put(message)
        receive(bus, "health", Health, lambda h: h.counters.get("frames", 0) == 8)
        bus.close()
        fusion = stack.processes["fusion"]
        stack.stop()
        assert fusion.returncode == 0
        assert "checkpointed on stop frames_since_view=8" in stack.log_tail("fusion")
    assert (tmp_path / "r1" / "s1" / "fusion.ckpt").is_file()


def test_a_view_whose_first_frames_never_came_is_refused_once_and_fused_when_sent_again(room_scans, tmp_path):
    """As a fusion restarted mid-view sees it: the view's last frames and its ViewDone, not its first
    frames. It republishes its latest state (the planner sends the goal again) instead of fusing a
    partial view; the view sent again in full is fused, the copies of the frames that came the first
    time skipped: the state is that of each frame fused once."""
    scan = room_scans(0)
    reference = SceneFusion(FusionConfig(localisation=LocalisationConfig(enabled=False)))
    for iteration in (0, 1):
        for message in scan.messages(scan.views[iteration]):
            reference.integrate(message)
        expected = reference.finish_view(scan.view_done(iteration))
    with _fusion_on_bus(tmp_path, restart=False) as (stack, session, bus, frames, views):

        def send_view(iteration: int, skip_first: int = 0) -> None:
            seqs = [frames.put(message) for message in scan.messages(scan.views[iteration])]
            done = scan.view_done(iteration)
            done.first_seq, done.last_seq = seqs[0] - skip_first, seqs[-1]  # as if the first ones went unheard
            views.put(done)

        send_view(0)
        receive(bus, "state", SceneState, lambda s: s.iteration == 0)
        send_view(1, skip_first=3)
        refused = receive(bus, "state", SceneState, lambda s: True)
        assert refused.iteration == 0
        health = receive(bus, "health", Health, lambda h: h.counters.get("views_refused_incomplete", 0) == 1)
        assert health.counters["views"] == 1
        send_view(1)  # capture sends the view's frames again
        fused = receive(bus, "state", SceneState, lambda s: True)
        assert fused.iteration == 1 and fused.objects
        health = receive(bus, "health", Health, lambda h: h.counters.get("views", 0) == 2)
        assert health.counters["duplicate_frames"] == 8 and health.counters["frames"] == 16
        assert _body(fused) == _body(expected)  # no frame counted twice (an object of one frame is not one of two)
        bus.close()


def test_a_fusion_whose_loop_stood_still_announces_its_latest_state_once_the_planner_can_hear_it():
    """SIGSTOPped (or starved) past frozen_after_s, fusion may have missed a ViewDone: it publishes
    its latest state when it runs again, and the planner retakes the view it lacks. Its session's
    lease may have run out meanwhile, and a state published before it has reconnected is lost:
    the announcement waits until the planner's token answers, or frozen_announce_wait_s."""
    import logging
    import time as clock
    from collections import Counter
    from types import SimpleNamespace

    from services.fusion.scene import FusionConfig
    from services.fusion.service import FusionService

    def stalled(wait_s: float, heard: list[bool]) -> SimpleNamespace:
        fusion = SimpleNamespace(config=FusionConfig(frozen_after_s=0.2, frozen_announce_wait_s=wait_s),
                                 fusion=SimpleNamespace(latest="state 1", iteration=1), counters=Counter(),
                                 log=logging.getLogger("test"), published=[], _announce_by=None,
                                 _ticked=clock.monotonic(), planner_heard=lambda: heard[0])
        fusion.state_publisher = SimpleNamespace(put=fusion.published.append)
        return fusion

    heard = [False]
    fusion = stalled(60.0, heard)
    FusionService.check_frozen(fusion)
    assert fusion.published == []
    clock.sleep(0.25)  # the loop stood still
    FusionService.check_frozen(fusion)
    assert fusion.published == [] and fusion.counters["freezes_announced"] == 1  # the session is not back yet
    heard[0] = True
    FusionService.check_frozen(fusion)
    assert fusion.published == ["state 1"]
    FusionService.check_frozen(fusion)
    assert fusion.published == ["state 1"]  # once

    fusion = stalled(0.1, [False])  # the planner never answers: announced after the wait all the same
    clock.sleep(0.25)
    FusionService.check_frozen(fusion)
    clock.sleep(0.15)
    FusionService.check_frozen(fusion)
    assert fusion.published == ["state 1"]


def test_a_view_waits_for_its_last_frame_when_a_restarted_capture_numbers_frames_again():
    """The frame taken before capture died had seq 7; the restarted capture's view is seqs 0-1:
    the view is finished on seq 1, not at once because 7 >= 1 (its last frame then fell into the
    next view)."""
    import logging
    from collections import Counter
    from types import SimpleNamespace

    from common.messages import RGBDFrame, ViewDone
    from services.fusion.scene import FusionConfig
    from services.fusion.service import FusionService

    finished = []
    fusion = SimpleNamespace(config=FusionConfig(), fusion=SimpleNamespace(integrate=lambda frame: None,
                                                                           holds=lambda frame: False),
                             counters=Counter(), log=logging.getLogger("test"), _frames_in_view=0,
                             _last_frame_seq=-1, _first_frame_seq=None, _pending=None)
    fusion.finish_or_refuse = lambda view: finished.append(view.iteration)

    def frame(seq):
        return RGBDFrame().stamped("r1", "s1", seq)

    FusionService.integrate(fusion, frame(7))  # before capture died
    fusion._pending = (ViewDone(iteration=2, first_seq=0, last_seq=1), 1e18)
    FusionService.integrate(fusion, frame(0))
    assert finished == []  # seq 1 is still to come
    FusionService.integrate(fusion, frame(1))
    assert finished == [2]


def test_a_frame_sent_again_is_skipped_and_still_finishes_the_view_waiting_for_it():
    """The planner resent a goal whose answers were lost; capture sends the view's frames again, one
    of which (seq 4, now 7) fusion has: its copy is not integrated again, and the view sent again
    (seqs 6-7) is finished on it."""
    import logging
    from collections import Counter
    from types import SimpleNamespace

    from common.messages import RGBDFrame, ViewDone
    from services.fusion.service import FusionService

    finished, integrated, held = [], [], set()

    def integrate(frame):
        integrated.append(frame.header.seq)
        held.add(int(frame.depth[0, 0]))  # what the frame shows stands for its identity

    fusion = SimpleNamespace(config=FusionConfig(), counters=Counter(), log=logging.getLogger("test"),
                             fusion=SimpleNamespace(integrate=integrate, holds=lambda frame: int(frame.depth[0, 0]) in held),
                             _frames_in_view=0, _last_frame_seq=-1, _first_frame_seq=None, _pending=None)
    fusion.finish_or_refuse = lambda view: finished.append(view.iteration)

    def frame(seq, captured):
        return RGBDFrame(depth=np.full((2, 2), captured, np.uint16)).stamped("r1", "s1", seq)

    FusionService.integrate(fusion, frame(4, captured=4))  # the view's first frame, before the router went
    fusion._pending = (ViewDone(iteration=2, first_seq=6, last_seq=7), 1e18)
    FusionService.integrate(fusion, frame(6, captured=3))  # sent again: the frame lost the first time
    assert finished == []
    FusionService.integrate(fusion, frame(7, captured=4))  # sent again: a copy of seq 4
    assert integrated == [4, 6] and finished == [2]
    assert fusion.counters["duplicate_frames"] == 1 and fusion.counters["frames"] == 2 and fusion._frames_in_view == 2
