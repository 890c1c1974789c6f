"""Tests of services/fusion/scene.py: the composed memory, bad frames, the state message, dense mode."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from common.codec import decode, encode
from common.messages import FREE, OBSTACLE, SceneState
from services.fusion.checkpoint import pack_state
from services.fusion.intake import FrameRejected
from services.fusion.scene import FusionConfig, SceneFusion


def _shifted(x_m: float) -> np.ndarray:
    """A 4x4 transform moving ``x_m`` metres along x."""
    shift = np.eye(4)
    shift[0, 3] = x_m
    return shift


def _spoiled(message, change):
    bad = copy.deepcopy(message)
    change(bad)
    return bad


BAD_FRAMES = {
    "nan pose": lambda f: f.T_world_cam.__setitem__((1, 3), np.nan),
    "scaled pose": lambda f: setattr(f, "T_world_cam", f.T_world_cam @ np.diag([2.0, 2.0, 2.0, 1.0])),
    "shape mismatch": lambda f: setattr(f, "depth", f.depth[:-1]),
    "zero depth": lambda f: setattr(f, "depth", np.zeros_like(f.depth)),
    "absurd focal length": lambda f: f.K.__setitem__((0, 0), 1e7),
    "principal point outside": lambda f: f.K.__setitem__((1, 2), -3.0),
    "kilometres away": lambda f: f.T_world_cam.__setitem__((0, 3), 1000.0),
}


def test_bad_frames_are_rejected_without_changing_the_state(room_scans):
    scan = room_scans(0)
    fusion = SceneFusion()
    for message in scan.messages(scan.views[0]):
        fusion.integrate(message)
    fusion.finish_view(scan.view_done(0))
    before = pack_state("r", "s", fusion.to_state())
    good = scan.messages(scan.views[1])[0]
    for name, change in BAD_FRAMES.items():
        with pytest.raises(FrameRejected):
            fusion.integrate(_spoiled(good, change))
        assert pack_state("r", "s", fusion.to_state()) == before, name
    fusion.integrate(good)
    assert pack_state("r", "s", fusion.to_state()) != before


def test_scene_state_holds_grid_layout_objects_and_memory(room_scans):
    scan = room_scans(0)
    fusion = SceneFusion()
    for message in scan.messages(scan.views[0]):
        fusion.integrate(message)
    state = fusion.finish_view(scan.view_done(0))
    state = decode(encode(state), SceneState)  # it travels
    assert state.iteration == 0 and state.robot_pose == scan.views[0].pose
    assert (state.grid.cells == FREE).sum() > 100 and (state.grid.cells == OBSTACLE).sum() > 100
    assert state.grid.obstacles.sum() < (state.grid.cells == OBSTACLE).sum()  # dilation
    assert len(state.layout.floor) >= 4 and state.objects
    for obj in state.objects:
        assert obj.version == 1 and obj.n_frames >= 1 and len(obj.points) >= 50
        assert sum(obj.category_scores.values()) == pytest.approx(1.0)
    expected = (sum(o.nbytes for o in fusion.tracker.objects.values()) + fusion.occupancy.nbytes
                + fusion.localiser.nbytes)
    assert state.bytes_held == expected and fusion.iteration == 0
    assert [o.id for o in state.objects] == sorted(o.id for o in state.objects)


def test_dense_mode_adds_the_tsdf_to_the_memory(room_scans):
    scan = room_scans(0)
    sparse, dense = SceneFusion(), SceneFusion(FusionConfig(dense=True))
    for message in scan.messages(scan.views[0])[:3]:
        sparse.integrate(message)
        dense.integrate(message)
    assert dense.dense.active_blocks > 50
    assert dense.bytes_held - sparse.bytes_held == dense.dense.nbytes >= dense.dense.active_blocks * 16**3 * 20


def test_a_copy_of_a_frame_of_the_current_or_the_last_view_is_held(room_scans):
    """Capture sends its last view's frames again when their answer or the view was lost: a copy of
    a frame fusion integrated in this view or the last one is held (the service skips it), also with
    a mask added since or a corrected map pose; a new frame, or one two views back, is not."""
    scan = room_scans(0)
    fusion = SceneFusion()
    first, second, later = scan.messages(scan.views[0]), scan.messages(scan.views[1]), scan.messages(scan.views[2])
    for message in first:
        fusion.integrate(message)
    assert all(fusion.holds(copy.deepcopy(message)) for message in first)
    assert not any(fusion.holds(message) for message in second)
    fusion.finish_view(scan.view_done(0))
    assert all(fusion.holds(message) for message in first)  # a resend of the view just fused
    moved = _spoiled(first[0], lambda f: setattr(f, "T_odom_cam", f.T_world_cam @ _shifted(0.1)))
    assert not fusion.holds(moved)  # another odometry pose: another frame
    fusion.integrate(moved)
    assert fusion.holds(_spoiled(moved, lambda f: setattr(f, "T_world_cam", f.T_world_cam @ _shifted(0.3))))  # map corrected
    assert fusion.holds(_spoiled(first[1], lambda f: setattr(f, "instance_mask", None)))
    assert not fusion.holds(_spoiled(first[1], lambda f: f.depth.__setitem__((0, 0), f.depth[0, 0] + 1)))
    for message in second:
        fusion.integrate(message)
    fusion.finish_view(scan.view_done(1))
    assert all(fusion.holds(message) for message in second) and fusion.holds(moved)
    assert not any(fusion.holds(message) for message in first[1:] + later)


def test_a_copy_without_masks_does_not_hold_one_with_them(room_scans):
    """A frame integrated without masks (no segmentation worker answered) holds its copies without
    masks, not a copy that has them: that one is integrated and brings the frame's objects."""
    scan = room_scans(0)
    fusion = SceneFusion()
    frame = scan.messages(scan.views[0])[0]
    assert frame.instance_mask is not None
    unmasked = _spoiled(frame, lambda f: (setattr(f, "instance_mask", None), setattr(f, "labels", [])))
    fusion.integrate(unmasked)
    assert fusion.holds(unmasked) and not fusion.holds(frame)
    fusion.integrate(frame)
    assert fusion.holds(frame) and fusion.holds(unmasked)
    fusion.finish_view(scan.view_done(0))
    assert fusion.holds(frame) and fusion.holds(unmasked)
    restored = SceneFusion()
    restored.load_state(fusion.to_state())
    assert restored.holds(frame) and restored.last_view_frames == fusion.last_view_frames
