"""Tests of services/fusion/objects.py: association over frames, fusion, cleaning, merge, split, versions.

The first tests feed hand-made detections (faces of boxes); the last ones scan simulated rooms and
check identities against the simulator's ground truth.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import open3d as o3d
import pytest

from common.messages import Layout, Wall
from services.fusion.intake import Detection
from services.fusion.localisation import LocalisationConfig
from services.fusion.objects import ObjectConfig, ObjectTracker
from services.fusion.scene import FusionConfig, SceneFusion
from services.fusion.voxels import voxel_downsample

EXACT_POSES = FusionConfig(localisation=LocalisationConfig(enabled=False))
"""The room scans' poses are exact: what is tested here is not the registration (test_localisation.py)."""


def face(lower, upper, axis: int, side: str, step: float = 0.01) -> np.ndarray:
    """Points on one face (``axis`` fixed at the ``side`` bound) of an axis-aligned box."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    ranges = [np.arange(lower[i], upper[i] + 1e-9, step) for i in range(3)]
    ranges[axis] = np.array([lower[axis] if side == "low" else upper[axis]])
    return np.stack(np.meshgrid(*ranges, indexing="ij"), -1).reshape(-1, 3)


def detection(points: np.ndarray, category: str = "cabinet", label: int = 1, score: float = 0.9) -> Detection:
    return Detection(label=label, category=category, score=score, points=points.astype(np.float32))


BOX = ([0.0, 0.0, 0.0], [0.6, 0.4, 0.8])


def test_views_of_one_box_sharing_a_face_are_one_object():
    tracker = ObjectTracker()
    front, right = face(*BOX, 1, "low"), face(*BOX, 0, "high")
    first = tracker.integrate([detection(front, label=11)])
    second = tracker.integrate([detection(np.vstack([front, right]), label=52)])
    third = tracker.integrate([detection(face(*BOX, 2, "high"), label=3, category="nightstand", score=0.5)])
    assert first == {11: 1} and second == {52: 1} and third == {3: 1}
    [obj] = tracker.objects.values()
    assert obj.n_frames == 3
    assert obj.probabilities() == pytest.approx({"cabinet": 1.8 / 2.3, "nightstand": 0.5 / 2.3})
    assert obj.category == "cabinet"
    np.testing.assert_allclose(obj.lower, BOX[0], atol=1e-6)
    np.testing.assert_allclose(obj.upper, BOX[1], atol=ObjectConfig().voxel_m)  # one point per voxel


def test_a_mask_that_bled_onto_floor_and_wall_leaves_the_box_its_own_size():
    """The box stands on the floor (z = 0) against a wall along y = 0.45; its mask also took a
    10 cm ring of floor round its foot and the wall above it."""
    front = face(*BOX, 1, "low")
    floor = face([-0.1, -0.1, 0.0], [0.7, 0.0, 0.0], 2, "low")
    wall = face([0.0, 0.45, 0.8], [0.6, 0.45, 1.0], 1, "low")
    structure = Layout(floor_z=0.0, walls=[Wall(p0=np.array([2.0, 0.45]), p1=np.array([-2.0, 0.45]))])
    bled = detection(np.vstack([front, floor, wall]))
    tracker = ObjectTracker()
    tracker.integrate([bled], structure)
    tracker.finalize_view(structure)
    [obj] = tracker.objects.values()
    np.testing.assert_allclose(obj.lower, [0.0, 0.0, ObjectConfig().floor_margin_m], atol=0.011)
    np.testing.assert_allclose(obj.upper, [0.6, 0.0, 0.8], atol=0.011)
    blind = ObjectTracker()  # no structure known: the box takes the bleed
    blind.integrate([bled])
    [bloated] = blind.objects.values()
    np.testing.assert_allclose(bloated.lower, [-0.1, -0.1, 0.0], atol=1e-6)
    np.testing.assert_allclose(bloated.upper, [0.7, 0.45, 1.0], atol=0.011)


def test_a_face_seen_alone_that_only_shares_an_edge_is_merged_at_the_view():
    tracker = ObjectTracker()
    tracker.integrate([detection(face(*BOX, 1, "low"))])
    tracker.integrate([detection(face(*BOX, 0, "high"))])  # touches the front along one edge only
    assert len(tracker.objects) == 2
    tracker.finalize_view()
    assert list(tracker.objects) == [1] and tracker.objects[1].n_frames == 2


def test_two_adjacent_objects_of_one_category_stay_apart():
    left = ([0.0, 0.0, 0.0], [0.6, 0.4, 0.8])
    right = ([0.65, 0.0, 0.0], [1.25, 0.4, 0.8])  # 5 cm apart
    tracker = ObjectTracker()
    both = tracker.integrate([detection(face(*left, 1, "low"), label=1), detection(face(*right, 1, "low"), label=2)])
    assert both == {1: 1, 2: 2}
    # Later each is seen alone from its outer corner: front and outer side, next to the other box.
    right_corner = np.vstack([face(*right, 1, "low"), face(*right, 0, "high")])
    left_corner = np.vstack([face(*left, 1, "low"), face(*left, 0, "low")])
    assert tracker.integrate([detection(right_corner, label=9)]) == {9: 2}
    assert tracker.integrate([detection(left_corner, label=4)]) == {4: 1}
    tracker.finalize_view()
    assert sorted(tracker.objects) == [1, 2]
    assert tracker.objects[1].upper[0] <= 0.6 + 1e-6 and tracker.objects[2].lower[0] >= 0.65 - 1e-6


def test_a_duplicate_never_seen_with_its_original_is_merged_at_the_view():
    tracker = ObjectTracker()
    tracker.integrate([detection(face(*BOX, 1, "low"), label=1)])
    tracker.integrate([detection(face(*BOX, 1, "high"), label=1)])  # the back face: 40 cm away, a new object
    assert len(tracker.objects) == 2
    tracker.integrate([detection(face(*BOX, 0, "low"), label=1)])  # the side face touches both
    tracker.finalize_view()
    [obj] = tracker.objects.values()
    assert obj.n_frames == 3 and obj.version == 1
    np.testing.assert_allclose(obj.upper - obj.lower, [0.6, 0.4, 0.8], atol=ObjectConfig().voxel_m)


def test_objects_detected_in_one_frame_never_merge():
    overlapping = ([0.3, 0.0, 0.0], [0.9, 0.4, 0.8])
    tracker = ObjectTracker()
    tracker.integrate([detection(face(*BOX, 1, "low"), label=1), detection(face(*overlapping, 1, "low"), label=2)])
    tracker.finalize_view()
    assert len(tracker.objects) == 2


def test_an_object_split_in_two_by_the_segmenter_stays_one_object():
    """Two labels on one box in one frame: the one the assignment leaves over lies within the
    object the other took (contact 1.0 >= fragment_min_contact), so both join it."""
    tracker = ObjectTracker()
    front = face(*BOX, 1, "low")
    tracker.integrate([detection(front, label=1)])
    left, right = front[front[:, 0] < 0.3], front[front[:, 0] >= 0.3]
    assert tracker.integrate([detection(left, label=5), detection(right, label=6)]) == {5: 1, 6: 1}
    [obj] = tracker.objects.values()
    assert obj.n_frames == 2 and obj.coobserved == set()
    assert obj.probabilities() == {"cabinet": 1.0}


def test_halves_first_seen_as_two_objects_merge_once_one_lies_within_the_other():
    """The first frame splits the box in two labels (two co-observed objects); the next sees it
    whole and it joins one half, which now holds the other: containment overrides the cannot-link."""
    tracker = ObjectTracker()
    front = face(*BOX, 1, "low")
    left, right = front[front[:, 0] < 0.3], front[front[:, 0] >= 0.3]
    assert tracker.integrate([detection(left, label=1), detection(right, label=2)]) == {1: 1, 2: 2}
    tracker.integrate([detection(front, label=1)])
    tracker.finalize_view()
    [obj] = tracker.objects.values()
    assert obj.id == 1 and obj.n_frames == 3
    np.testing.assert_allclose(obj.upper[0] - obj.lower[0], 0.6, atol=ObjectConfig().voxel_m)


def test_two_touching_boxes_of_one_category_stay_two_objects():
    left = ([0.0, 0.0, 0.0], [0.6, 0.4, 0.8])
    right = ([0.6, 0.0, 0.0], [1.2, 0.4, 0.8])  # touching: no gap at all
    tracker = ObjectTracker()
    fronts = [detection(face(*left, 1, "low"), label=1), detection(face(*right, 1, "low"), label=2)]
    assert tracker.integrate(fronts) == {1: 1, 2: 2}
    tracker.integrate([detection(face(*right, 0, "high"), label=3)])  # the right box's outer side, alone
    tracker.finalize_view()
    assert sorted(tracker.objects) == [1, 2]
    assert tracker.objects[1].upper[0] <= 0.6 + 1e-6 and tracker.objects[2].lower[0] >= 0.6 - 1e-6
    assert tracker.objects[2].upper[1] - tracker.objects[2].lower[1] == pytest.approx(0.4, abs=0.02)


def test_a_one_frame_blip_is_not_reported_until_seen_again():
    tracker = ObjectTracker()
    blip = face([2.0, 0.0, 0.3], [2.2, 0.0, 0.5], 1, "low")  # 21 x 21 points: below report_min_points
    whole = face(*BOX, 1, "low")  # 61 x 81 points: reported after one frame
    assert len(blip) < ObjectConfig().report_min_points <= len(voxel_downsample(whole, ObjectConfig().voxel_m)[0])
    tracker.integrate([detection(whole, label=1), detection(blip, label=2, category="lamp")])
    tracker.finalize_view()
    assert sorted(tracker.objects) == [1, 2]
    assert [obj.id for obj in tracker.reported()] == [1]
    tracker.integrate([detection(blip + 0.003, label=7, category="lamp")])
    assert [obj.id for obj in tracker.reported()] == [1, 2]


def test_a_cloud_that_falls_apart_is_split_and_debris_dropped():
    glued = np.vstack([face(*BOX, 1, "low"), face([2.0, 0, 0], [2.3, 0.3, 0.5], 1, "low"),
                       np.array([[0.3, 0.0, 1.5]])])  # and one stray point above
    tracker = ObjectTracker()
    tracker.integrate([detection(glued, label=1)])
    tracker.finalize_view()
    assert sorted(tracker.objects) == [1, 2]
    main, split = tracker.objects[1], tracker.objects[2]
    assert main.upper[0] < 0.7 and split.lower[0] > 1.9
    assert main.upper[2] <= 0.8 + 1e-6  # the stray point went with outlier removal
    assert split.probabilities() == {"cabinet": 1.0} and split.version == 1


def test_version_changes_only_when_the_cloud_changes_materially():
    tracker = ObjectTracker()
    front = face(*BOX, 1, "low")
    tracker.integrate([detection(front)])
    tracker.finalize_view()
    [obj] = tracker.objects.values()
    assert obj.version == 1
    tracker.integrate([detection(front + 0.002)])  # the same surface again, within its voxels
    tracker.finalize_view()
    assert obj.version == 1
    tracker.integrate([detection(face(*BOX, 2, "high"))])
    tracker.finalize_view()
    assert obj.version == 2


def test_clouds_are_voxelised_and_capped():
    config = ObjectConfig(voxel_m=0.01, max_points=500)
    tracker = ObjectTracker(config)
    dense = face(*BOX, 1, "low", step=0.005)
    tracker.integrate([detection(dense)])
    [obj] = tracker.objects.values()
    assert len(obj.points) <= 500 and obj.voxel_m > 0.01
    np.testing.assert_array_equal(np.diff(obj.keys) > 0, True)
    assert ObjectTracker().integrate([detection(dense[:10])]) == {}  # too few points to be an object


def _ground_truth_owners(sim_objects, objects) -> dict[int, tuple[int, float]]:
    """Object id -> (the ground-truth instance nearest to most of its points, the fraction it owns)."""
    scene = o3d.t.geometry.RaycastingScene()
    for obj in sim_objects:
        scene.add_triangles(o3d.core.Tensor(np.asarray(obj.mesh.vertices, np.float32)),
                            o3d.core.Tensor(np.asarray(obj.mesh.faces, np.uint32)))
    owners = {}
    for obj in objects:
        nearest = scene.compute_closest_points(o3d.core.Tensor(obj.points.astype(np.float32)))["geometry_ids"]
        instance, count = Counter((nearest.numpy() + 1).tolist()).most_common(1)[0]
        owners[obj.id] = (instance, count / len(obj.points))
    return owners


@pytest.mark.parametrize("seed", [0, 3])
def test_object_ids_stay_with_their_instances_across_views(room_scans, tiny_catalog, seed):
    """After every view each object is one instance and each instance one object, and an instance
    keeps its object id from one view's state to the next."""
    from sim.world import World

    scan = room_scans(seed)
    fusion = SceneFusion(EXACT_POSES)
    held: dict[int, int] = {}
    """Instance -> id of the object holding it after the previous view."""
    kept = carried = 0
    with World(scan.spec, tiny_catalog) as world:
        for iteration, view in enumerate(scan.views):
            for message in scan.messages(view):
                fusion.integrate(message)
            state = fusion.finish_view(scan.view_done(iteration))
            owners = _ground_truth_owners(world.objects, state.objects)
            assert all(purity >= 0.9 for _, purity in owners.values()), (iteration, owners)
            now = {instance: object_id for object_id, (instance, _) in owners.items()}
            assert len(now) == len(owners), f"an instance split into several objects: {owners}"
            carried += len(held.keys() & now.keys())
            kept += sum(now[instance] == object_id for instance, object_id in held.items() if instance in now)
            held = now
    assert carried >= 10 and kept == carried
    assert len(held) >= 0.8 * len(scan.spec.objects)
