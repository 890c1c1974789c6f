"""Tests of services/fusion/checkpoint.py and of restoring a SceneFusion from its checkpoint."""

from __future__ import annotations

import numpy as np
import pytest

from common.atomic import write_atomic
from common.codec import encode
from services.fusion.checkpoint import (
    checkpoint_path,
    checkpoint_root,
    load_checkpoint,
    pack_state,
    save_checkpoint,
    unpack_state,
)
from services.fusion.scene import FusionConfig, SceneFusion


def test_state_trees_round_trip_with_their_dtypes():
    state = {"grid": np.arange(6, dtype=np.uint16).reshape(2, 3), "cloud": np.ones((4, 3), np.float32),
             "mask": np.array([True, False]), "nested": [{"keys": np.array([-5, 7], np.int64), "votes": {"chair": 0.5}}],
             "blob": b"\x00\x01", "count": np.int64(3), "none": None}
    restored = unpack_state(pack_state("r1", "s1", state), "r1", "s1")
    for name in ("grid", "cloud", "mask"):
        assert restored[name].dtype == state[name].dtype
        np.testing.assert_array_equal(restored[name], state[name])
    np.testing.assert_array_equal(restored["nested"][0]["keys"], [-5, 7])
    assert restored["nested"][0]["votes"] == {"chair": 0.5} and restored["blob"] == b"\x00\x01"
    assert restored["count"] == 3 and restored["none"] is None
    restored["grid"][0, 0] = 9  # writable, not a view of the payload


def test_a_checkpoint_of_another_robot_scan_or_format_is_refused():
    payload = pack_state("r1", "s1", {})
    with pytest.raises(ValueError, match="scan 's1', expected 'r1' 's2'"):
        unpack_state(payload, "r1", "s2")
    with pytest.raises(ValueError, match="does not parse"):
        unpack_state(b"\xc1garbage", "r1", "s1")


def test_checkpoint_files_are_replaced_atomically(tmp_path, monkeypatch):
    path = checkpoint_path(str(tmp_path), "robot0", "scan/with odd:chars")
    assert path.name == "fusion.ckpt" and path.parent.parent.name == "robot0" and "/" not in path.parent.name
    assert load_checkpoint(path, "robot0", "x") == (None, [])
    save_checkpoint(path, "robot0", "x", {"a": 1})
    write_atomic(path, pack_state("robot0", "x", {"a": 2}))
    assert load_checkpoint(path, "robot0", "x") == ({"a": 2}, [])
    assert sorted(p.name for p in path.parent.iterdir()) == ["fusion.ckpt", "fusion.ckpt.mirror"]  # no temporary left
    monkeypatch.setenv("RECOMPOSE_CACHE", str(tmp_path / "cache"))
    assert checkpoint_root("") == tmp_path / "cache" / "state"
    assert checkpoint_root(str(tmp_path / "mine")) == tmp_path / "mine"


@pytest.mark.parametrize("dense, views", [(False, 2), (True, 1)])
def test_restoring_a_checkpoint_gives_the_identical_state_and_continues_identically(room_scans, tmp_path, dense,
                                                                                    views):
    scan = room_scans(0)
    config = FusionConfig(dense=dense)
    original = SceneFusion(config)
    for iteration in range(views):
        for message in scan.messages(scan.views[iteration]):
            original.integrate(message)
        original.finish_view(scan.view_done(iteration))
    path = checkpoint_path(str(tmp_path), "r1", "s1")
    save_checkpoint(path, "r1", "s1", original.to_state())
    restored = SceneFusion(config)
    restored.load_state(load_checkpoint(path, "r1", "s1")[0])
    assert encode(restored.latest) == encode(original.latest)
    assert restored.iteration == views - 1 and restored.n_frames == original.n_frames
    assert pack_state("r1", "s1", restored.to_state()) == pack_state("r1", "s1", original.to_state())
    assert restored.bytes_held == original.bytes_held
    assert all(restored.holds(message) for message in scan.messages(scan.views[views - 1]))  # copies still known
    for fusion in (original, restored):
        for message in scan.messages(scan.views[views])[:3]:
            fusion.integrate(message)
    assert encode(restored.finish_view(scan.view_done(views))) == encode(original.finish_view(scan.view_done(views)))
    with pytest.raises(ValueError, match="dense mode"):
        SceneFusion(FusionConfig(dense=not dense)).load_state(original.to_state())


def test_a_corrupt_checkpoint_is_restored_from_its_mirror_copy(tmp_path):
    path = checkpoint_path(str(tmp_path), "r1", "s1")
    save_checkpoint(path, "r1", "s1", {"view": 1})
    save_checkpoint(path, "r1", "s1", {"view": 2})
    assert load_checkpoint(path, "r1", "s1") == ({"view": 2}, [])
    assert sorted(p.name for p in path.parent.iterdir()) == ["fusion.ckpt", "fusion.ckpt.mirror"]
    path.write_bytes(path.read_bytes()[:7])  # cut short on disk
    state, unusable = load_checkpoint(path, "r1", "s1")
    assert state == {"view": 2}  # nothing lost
    assert len(unusable) == 1 and unusable[0].startswith("fusion.ckpt: ValueError: checkpoint does not parse")
    path.with_name("fusion.ckpt.mirror").write_bytes(b"\xc1")
    state, unusable = load_checkpoint(path, "r1", "s1")
    assert state is None and len(unusable) == 2
