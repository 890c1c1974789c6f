"""The recomposition half of the loop: caching by version, batching over workers, failures."""

from __future__ import annotations

import dataclasses

import numpy as np
from planner_experts import fake_perception, fake_retrieval
from planner_rooms import box_scan, room_grid, room_layout, scene_state

from common.messages import ObjectState, RobotPose
from common.obb import OBB
from services.planner.methods import METHODS
from services.planner.recomposer import Recomposer, RecomposerConfig, split_batches

BOXES = {1: OBB.from_yaw([1.0, 1.0, 0.375], 0.0, [1.2, 0.8, 0.75]), 2: OBB.from_yaw([1.0, 1.0, 0.95], 0.0, [0.3, 0.3, 0.4]),
         3: OBB.from_yaw([3.0, 2.0, 0.45], 0.4, [0.5, 0.5, 0.9])}
CATEGORIES = {1: "table", 2: "lamp", 3: "chair"}


def _state(iteration, versions, seed=0):
    objects = [ObjectState(id=i, category_scores={CATEGORIES[i]: 1.0}, version=v, n_frames=2,
                           points=box_scan(BOXES[i], seed=seed + i).astype(np.float32))
               for i, v in versions.items()]
    return scene_state(iteration, room_grid(5.0, 4.0), room_layout(5.0, 4.0), objects, RobotPose(0.5, 0.5, 0.0))


def _calls(pool, method):
    return [requests for name, requests in pool.calls if name == method]


def test_split_batches():
    assert split_batches(list(range(7)), 3) == [[0, 1], [2, 3, 4], [5, 6]]
    assert split_batches([1, 2], 5) == [[1], [2]]
    assert split_batches([], 3) == []


def test_only_new_or_changed_objects_are_posed_and_retrieved(tiny_catalog):
    perception, retrieval = fake_perception(), fake_retrieval(tiny_catalog)
    recomposer = Recomposer(perception, retrieval, METHODS["ours"], RecomposerConfig())
    first = recomposer.update(_state(0, {1: 1, 2: 1, 3: 1}))
    assert [o.id for o in first.recomposition.objects] == [1, 2, 3]
    assert first.posed == 3 and first.retrieved == 3 and not first.failures
    for placed in first.recomposition.objects:  # each carries the pose expert's box beside the refined one
        np.testing.assert_allclose(placed.estimate.center, recomposer.poses[placed.id][1].obb.center)
    second = recomposer.update(_state(1, {1: 1, 2: 1, 3: 2}, seed=0))  # only the chair's cloud changed
    pose_requests = _calls(perception, "pose")[-1]
    assert [o.id for r in pose_requests for o in r.objects] == [3]
    retrieve_requests = _calls(retrieval, "retrieve")[-1]
    assert [q.scan.id for r in retrieve_requests for q in r.queries] == [3]
    assert second.posed == 1 and second.retrieved == 1
    assert len(_calls(perception, "relate")) == 2  # relate sees the whole graph every time
    relate = _calls(perception, "relate")[-1][0]
    assert [o.id for o in relate.objects] == [1, 2, 3] and len(relate.layout.walls) == 4
    assert recomposer.update(_state(2, {1: 1, 3: 2})).recomposition.objects[-1].id == 3  # the lamp is gone
    assert set(recomposer.poses) == {1, 3}


def test_batches_spread_over_the_live_workers(tiny_catalog):
    perception = fake_perception(names=("a", "b", "c"))
    retrieval = fake_retrieval(tiny_catalog, names=("a", "b"))
    Recomposer(perception, retrieval, METHODS["ours"], RecomposerConfig()).update(_state(0, {1: 1, 2: 1, 3: 1}))
    assert len(_calls(perception, "pose")[0]) == 3
    assert len(_calls(retrieval, "retrieve")[0]) == 2


def test_a_failing_expert_leaves_cached_results(tiny_catalog):
    perception, retrieval = fake_perception(), fake_retrieval(tiny_catalog)
    recomposer = Recomposer(perception, retrieval, METHODS["ours"], RecomposerConfig())
    recomposer.update(_state(0, {1: 1, 2: 1}))
    perception.failing = {"pose", "relate"}
    retrieval.failing = {"retrieve"}
    step = recomposer.update(_state(1, {1: 2, 2: 1, 3: 1}))
    assert len(step.failures) == 3 and all("no reply" in f for f in step.failures)
    assert [o.id for o in step.recomposition.objects] == [1, 2]  # the new chair waits for the experts
    assert recomposer.relations.object_ids.tolist() == [1, 2]
    perception.failing, retrieval.failing = set(), set()
    recovered = recomposer.update(_state(2, {1: 2, 2: 1, 3: 1}))
    assert [o.id for o in recovered.recomposition.objects] == [1, 2, 3] and not recovered.failures


def test_method_switches_reach_the_requests(tiny_catalog):
    perception, retrieval = fake_perception(), fake_retrieval(tiny_catalog)
    classical = Recomposer(perception, retrieval, METHODS["classical"], RecomposerConfig())
    classical.update(_state(0, {1: 1}))
    assert _calls(perception, "pose")[0][0].preset == "classical"
    assert _calls(perception, "relate")[0][0].preset == "classical"
    assert _calls(retrieval, "retrieve")[0][0].preset == "classical"
    no_layout = Recomposer(perception, retrieval, METHODS["no-layout"], RecomposerConfig())
    no_layout.update(_state(0, {1: 1}))
    assert len(_calls(perception, "relate")[-1][0].layout.walls) == 0
    perception.calls.clear()
    no_opt = Recomposer(perception, retrieval, METHODS["no-opt"], RecomposerConfig())
    step = no_opt.update(_state(0, {1: 1, 2: 1}))
    assert not _calls(perception, "relate") and len(step.recomposition.objects) == 2
    assert step.recomposition.relations.support.shape == (0, 2)


def test_a_moved_box_is_retrieved_again(tiny_catalog):
    perception, retrieval = fake_perception(), fake_retrieval(tiny_catalog)
    recomposer = Recomposer(perception, retrieval, METHODS["ours"], RecomposerConfig())
    recomposer.update(_state(0, {1: 1, 3: 1}))
    moved = dataclasses.replace(recomposer.poses[3][1], obb=OBB.from_yaw([3.1, 2.0, 0.45], 0.4, [0.5, 0.5, 0.9]))
    recomposer.poses[3] = (1, moved)  # as if relate had shifted the chair by 10 cm
    recomposer.update(_state(1, {1: 1, 3: 1}))
    assert [q.scan.id for r in _calls(retrieval, "retrieve")[-1] for q in r.queries] == [3]


def test_retrieval_picks_the_facing_unless_told_to_trust_the_pose_front(tiny_catalog):
    perception = fake_perception()
    estimate = perception.handlers["pose"]

    def pose_with_front(request):  # a pose network's boxes: the front is predicted
        reply = estimate(request)
        for result in reply.results:
            result.obb = dataclasses.replace(result.obb, front_known=True)
        return reply

    perception.handlers["pose"] = pose_with_front
    for picks_facing, sent in ((True, False), (False, True)):
        retrieval = fake_retrieval(tiny_catalog)
        config = RecomposerConfig(retrieval_picks_facing=picks_facing)
        step = Recomposer(perception, retrieval, METHODS["ours"], config).update(_state(0, {1: 1, 3: 1}))
        queries = [q for r in _calls(retrieval, "retrieve")[0] for q in r.queries]
        assert [q.obb.front_known for q in queries] == [sent, sent]
        assert len(step.recomposition.objects) == 2
