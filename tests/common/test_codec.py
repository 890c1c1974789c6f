"""Wire codec: round trips of every message type, validation errors, and fuzzing."""

from __future__ import annotations

import dataclasses
import tracemalloc

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import common.codec as codec
import common.messages as m
import common.rpc_messages as r
from common.codec import REGISTRY, MessageError, decode, encode
from common.obb import OBB

RNG = np.random.default_rng(7)
BOX = OBB.from_yaw([1.0, 2.0, 0.4], 0.3, [0.5, 0.6, 0.8], front_known=True)
LAYOUT = m.Layout(floor=np.array([[0, 0], [4, 0], [4, 3], [0, 3.0]]), floor_z=0.01,
                  walls=[m.Wall(p0=np.array([0, 0.0]), p1=np.array([4, 0.0]), height=2.6)])
SCAN = r.ObjectScan(id=3, points=RNG.normal(size=(50, 3)).astype(np.float32), category_scores={"chair": 0.8})
PLACED = m.PlacedObject(id=3, category="chair", cad_id="chair_001", translation=np.array([1, 2, 0.4]),
                        obb=BOX, score=0.7, candidates=[m.Candidate(cad_id="chair_002", score=0.5)])

SAMPLES: list = [
    m.RGBDFrame(K=np.array([[615.0, 0, 320], [0, 615, 240], [0, 0, 1]]), width=8, height=6,
                T_world_cam=np.eye(4), T_odom_cam=np.eye(4), color=RNG.integers(0, 255, (6, 8, 3), dtype=np.uint8),
                depth=RNG.integers(0, 5000, (6, 8), dtype=np.uint16),
                instance_mask=RNG.integers(0, 3, (6, 8), dtype=np.int32),
                labels=[m.InstanceLabel(label=1, category="chair", score=0.9, category_scores={"chair": 0.9, "sofa": 0.1})]),
    m.ViewDone(iteration=2, pose=m.RobotPose(1, 2, 0.5), odom_pose=m.RobotPose(1.1, 2, 0.4), first_seq=10,
               last_seq=12, odometry=m.Odometry(distance_m=3.5, motion_s=9.0)),
    m.NavGoal(iteration=3, target=m.RobotPose(2, 1, -1.0), camera_pitch=0.3,
              path=np.array([[0, 0], [1, 1], [2, 1.0]]), reason="frontier"),
    m.NavStatus(iteration=3, state="failed", pose=m.RobotPose(1, 1, 0), detail="blocked", last_view=True),
    m.SceneState(iteration=4, grid=m.OccupancyGrid(cells=np.ones((5, 7), np.uint8),
                                                   obstacles=np.zeros((5, 7), np.uint8),
                                                   origin=np.array([-1.0, -2.0]), resolution=0.05),
                 layout=LAYOUT, objects=[m.ObjectState(id=1, category_scores={"table": 1.0},
                                                       points=RNG.normal(size=(20, 3)).astype(np.float32),
                                                       version=2, n_frames=3)],
                 robot_pose=m.RobotPose(0.5, 0.5, 0.1), bytes_held=12345),
    m.Recomposition(iteration=4, layout=LAYOUT, objects=[PLACED],
                    relations=m.Relations(support=np.array([[3, -1]]), object_ids=np.array([3]),
                                          correlation=np.ones((1, 1), np.float32))),
    m.Interest(iteration=1, frontier_points=np.zeros((2, 3), np.float32),
               heat_voxels=np.ones((3, 3), np.float32), heat=np.array([0.7, 0.9, 1.0], np.float32),
               candidates=[m.ViewCandidate(target=m.RobotPose(1, 0, 0), heat=0.9, cost=2.0)], chosen=0),
    m.ScanDone(iterations=9, reason="no candidate view"),
    m.Health(service="fusion", instance="r-0", counters={"received": 3}, latency_ms_p50=1.5, rss_mb=100),
    r.PoseRequest(objects=[SCAN], floor_z=0.0, preset="classical"),
    r.PoseReply(results=[r.PoseResult(id=3, obb=BOX, feature=np.ones(16, np.float32))], implementation="x"),
    r.RelateRequest(objects=[r.GraphObject(id=3, category="chair", obb=BOX, feature=np.ones(4, np.float32))],
                    layout=LAYOUT),
    r.RelateReply(obbs=[BOX], object_ids=np.array([3]), correlation=np.ones((1, 1), np.float32),
                  support=np.zeros((0, 2), np.int64)),
    r.SegmentRequest(frames=[r.SegmentFrame(K=np.array([[615.0, 0, 4], [0, 615, 3], [0, 0, 1]]), T_world_cam=np.eye(4),
                                            color=RNG.integers(0, 255, (6, 8, 3), dtype=np.uint8),
                                            depth=RNG.integers(0, 5000, (6, 8), dtype=np.uint16))],
                     preset="learned"),
    r.SegmentReply(results=[r.FrameMasks(instance_mask=RNG.integers(0, 3, (6, 8), dtype=np.int32),
                                         instances=[m.InstanceLabel(label=1, category="sofa", score=0.6,
                                                                    category_scores={"sofa": 0.7, "chair": 0.3})])],
                   implementation="learned"),
    r.RetrieveRequest(queries=[r.RetrievalQuery(scan=SCAN, obb=BOX)], catalog="abc"),
    r.RetrieveReply(objects=[PLACED]),
    r.Probe(payload=b"abc", work_iterations=5),
    r.ProbeReply(payload=b"abc", worker="w1", checksum=42),
    r.RpcError(code="bad_request", detail="empty cloud", worker="w1"),
    m.LocalisationCorrection(iteration=3, T_map_odom=np.eye(4), T_map_cam=np.eye(4), T_odom_cam=np.eye(4),
                             accepted=True, fitness=0.8, rmse_m=0.01),
    m.OperatorCommand(command="pause", reason="a person in the way", id="4f1c"),
    m.OperatorState(state="paused", holds=["paused", "planner silent"], answered="pause", answered_id="4f1c"),
    m.Heartbeat(period_s=0.1),
]


def assert_same(a, b, path="msg"):
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.shape == b.shape, path
        np.testing.assert_array_equal(a, b, err_msg=path)
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{path}[{i}]")
    else:
        assert a == b, path


def test_every_message_type_has_a_sample():
    assert {type(s).__name__ for s in SAMPLES} == set(REGISTRY)


@pytest.mark.parametrize("sample", SAMPLES, ids=lambda s: type(s).__name__)
def test_round_trip(sample):
    sample.stamped("robot1", "scan7", 11)
    decoded = decode(encode(sample), type(sample))
    assert_same(sample, decoded)
    assert decoded.header.robot == "robot1" and decoded.header.seq == 11


def test_arrays_decode_without_copy_and_read_only():
    payload = encode(SAMPLES[0])
    frame = decode(payload)
    assert not frame.depth.flags.writeable and not frame.depth.flags.owndata


def test_encode_casts_to_declared_dtype():
    state = m.ObjectState(points=np.zeros((4, 3), np.float64))
    msg = m.SceneState(objects=[state])
    assert decode(encode(msg)).objects[0].points.dtype == np.float32


def _raw(sample) -> dict:
    return msgpack.unpackb(encode(sample), raw=False)


@pytest.mark.parametrize("mutate, needle", [
    (lambda d: d.update(type="Nope"), "unknown message type"),
    (lambda d: d.update(version=3), "v2 expected"),
    (lambda d: d.pop("depth"), "RGBDFrame.depth: missing"),
    (lambda d: d["depth"].update(dtype="<f4"), "expected dtype <u2"),
    (lambda d: d["depth"].update(shape=[6, 9]), "is 9 but W = 8"),
    (lambda d: d["depth"].update(data=b"12"), "needs 96 bytes"),
    (lambda d: d.update(width=0), "outside [1"),
    (lambda d: d.update(width=1.5), "expected int"),
    (lambda d: d["K"].update(data=np.full(9, np.nan).tobytes()), "NaN"),
    (lambda d: d.update(depth_scale=float("inf")), "finite"),
    (lambda d: d["labels"][0].update(score=2.0), "outside [0.0, 1.0]"),
    (lambda d: d["depth"].update(shape=[2**21, 8]), "dim 0 must be an int"),
])
def test_invalid_payloads_name_the_problem(mutate, needle):
    raw = _raw(SAMPLES[0])
    mutate(raw)
    with pytest.raises(MessageError, match=None) as info:
        decode(msgpack.packb(raw, use_bin_type=True))
    assert needle in str(info.value)


def test_expected_type_is_enforced():
    with pytest.raises(MessageError, match="expected ViewDone"):
        decode(encode(SAMPLES[7]), m.ViewDone)


def test_oversize_payload_rejected(monkeypatch):
    monkeypatch.setattr(codec, "MAX_MESSAGE_BYTES", 100)
    with pytest.raises(MessageError, match="exceed the cap"):
        decode(encode(SAMPLES[0]))


PAYLOADS = [encode(s.stamped("r", "s", 1)) for s in SAMPLES]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=2048))
def test_fuzz_random_bytes(data):
    try:
        decode(data)
    except MessageError:
        pass


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(PAYLOADS), st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)),
                                            min_size=1, max_size=8),
       st.integers(0, 64))
def test_fuzz_mutated_messages(payload, flips, cut):
    data = bytearray(payload)
    for position, value in flips:
        data[position % len(data)] = value
    if cut:
        data = data[: max(0, len(data) - cut)]
    try:
        msg = decode(bytes(data))
    except MessageError:
        return
    encode(msg)  # whatever decodes must be a valid message that encodes again


@settings(max_examples=300, deadline=None)
@given(st.recursive(st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1) | st.floats() | st.text(max_size=8)
                    | st.binary(max_size=16),
                    lambda children: st.lists(children, max_size=4)
                    | st.dictionaries(st.text(max_size=8), children, max_size=4), max_leaves=20),
       st.sampled_from(SAMPLES))
def test_fuzz_structured_values(value, sample):
    raw = _raw(sample)
    for key in list(raw)[6:]:
        mutated = dict(raw, **{key: value})
        try:
            decode(msgpack.packb(mutated, use_bin_type=True))
        except MessageError:
            pass


# ---------------------------------------------------------------- amplification: bounded decoding

PLACEHOLDER = "\x00placeholder\x00"
"""A str put where hostile bytes go; its packed form is then replaced by them."""


def _with_junk(sample, place, junk: bytes) -> bytes:
    """The sample's payload with ``junk`` (raw msgpack bytes) at ``place`` (a function of the raw map)."""
    raw = _raw(sample.stamped("r", "s", 1))
    place(raw)
    return msgpack.packb(raw, use_bin_type=True).replace(msgpack.packb(PLACEHOLDER), junk)


def _empty_arrays(count: int) -> bytes:
    return b"\xdd" + count.to_bytes(4, "big") + b"\x90" * count


def _nested(depth: int) -> bytes:
    return b"\x91" * depth + b"\xc0"


def _big_map(count: int) -> bytes:
    return b"\xdf" + count.to_bytes(4, "big") + b"\xa1a\xc0" * count


def _candidates(count: int) -> bytes:
    return b"\xdd" + count.to_bytes(4, "big") + msgpack.packb({"cad_id": "chair_002", "score": 0.5}) * count


def _rejected_cheaply(payload: bytes) -> str:
    """decode's MessageError for ``payload``, asserting its peak Python memory is < 20x the payload."""
    tracemalloc.start()
    try:
        with pytest.raises(MessageError) as info:
            decode(payload)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 * len(payload) + 2**20, f"peak {peak} bytes for a {len(payload)}-byte payload"
    return str(info.value)


NAV_GOAL = SAMPLES[2]
RECOMPOSITION = SAMPLES[5]


def _three_objects_of_100k_candidates(raw):
    raw["objects"] = [dict(raw["objects"][0], candidates=PLACEHOLDER) for _ in range(3)]


@pytest.mark.parametrize("sample, place, junk, needle", [
    (NAV_GOAL, lambda d: d.update(junk=PLACEHOLDER), _empty_arrays(4_000_000), "NavGoal: unknown key str 'junk'"),
    (NAV_GOAL, lambda d: d["target"].update(junk=PLACEHOLDER), _empty_arrays(4_000_000),
     "NavGoal.target: unknown key str 'junk'"),
    (NAV_GOAL, lambda d: d.update(reason=PLACEHOLDER), _nested(100_000), "NavGoal.reason: expected a scalar"),
    (NAV_GOAL, lambda d: d.update(target=PLACEHOLDER), _big_map(1_000_000), "NavGoal.target: unknown key str 'a'"),
    (m.Health(counters={"a": 1}), lambda d: d.update(counters=PLACEHOLDER), _big_map(4_000_000),
     "Health.counters: expected a map of at most 100000 entries"),
    (RECOMPOSITION, lambda d: d["objects"][0].update(candidates=PLACEHOLDER), _candidates(500_000),
     "candidates: expected a list of at most 100000 entries, got 500000"),
    (RECOMPOSITION, _three_objects_of_100k_candidates, _candidates(100_000),
     "map entries and list items"),
    (RECOMPOSITION, lambda d: d.update(objects=PLACEHOLDER), _nested(100_000),
     "Recomposition.objects[0]: expected a PlacedObject map, got a msgpack array"),
], ids=["unknown-key-4M-arrays", "nested-unknown-key", "deep-nesting", "1M-map-in-record", "4M-map-field",
        "500k-candidates", "3x100k-candidates", "deep-list"])
def test_amplification_rejected_cheaply(sample, place, junk, needle):
    assert needle in _rejected_cheaply(_with_junk(sample, place, junk))


def test_message_map_claiming_4m_entries_names_its_first_unknown_key():
    body = encode(SAMPLES[4])[1:]
    payload = b"\xdf" + (4_000_000 + 12).to_bytes(4, "big") + body + b"\xa1z\xc0" * 4_000_000
    assert "unknown key str 'z'" in _rejected_cheaply(payload)


@pytest.mark.parametrize("mutate, needle", [
    (lambda d: d.update(version=True), "v2 expected, got bool True"),
    (lambda d: d.update(version=2.0), "v2 expected, got float 2.0"),
    (lambda d: d.update(seq=True), "expected int"),
    (lambda d: d.update(extra=1), "unknown key str 'extra'"),
    (lambda d: d["pose"].update(z=1.0), "ViewDone.pose: unknown key str 'z'"),
    (lambda d: d["T_world_cam"].update(order="C"), "T_world_cam: expected an array map"),
])
def test_loose_header_and_keys_rejected(mutate, needle):
    raw = _raw(SAMPLES[1])
    mutate(raw)
    with pytest.raises(MessageError) as info:
        decode(msgpack.packb(raw, use_bin_type=True))
    assert needle in str(info.value)


def test_repeated_key_and_trailing_bytes_rejected():
    payload = encode(SAMPLES[7])
    repeated = bytes([payload[0] + 1]) + payload[1:] + msgpack.packb("reason") + msgpack.packb("again")
    with pytest.raises(MessageError, match="reason: appears twice"):
        decode(repeated)
    with pytest.raises(MessageError, match="trailing bytes"):
        decode(payload + b"\xc0")
    health = encode(m.Health(counters={"a": 1}))
    twice = health.replace(b"\x81\xa1a\x01", b"\x82\xa1a\x01\xa1a\x02")
    with pytest.raises(MessageError, match=r"Health.counters\['a'\]: appears twice"):
        decode(twice)


def test_payload_larger_than_its_type_can_need_rejected_before_reading():
    payload = _with_junk(SAMPLES[7], lambda d: d.update(reason=PLACEHOLDER), b"\xdb" + (2**21).to_bytes(4, "big")
                         + b"x" * 2**21)
    assert "a ScanDone can need" in _rejected_cheaply(payload)


AMPLIFIERS = {"empty arrays": _empty_arrays, "nesting": _nested, "map": _big_map, "candidates": _candidates}
PLACES = {
    "unknown top-level key": lambda d: d.update(junk=PLACEHOLDER),
    "unknown record key": lambda d: d["layout"].update(junk=PLACEHOLDER),
    "list field": lambda d: d.update(objects=PLACEHOLDER),
    "list field of a record": lambda d: d["objects"][0].update(candidates=PLACEHOLDER),
    "array field": lambda d: d["layout"].update(floor=PLACEHOLDER),
    "shape": lambda d: d["objects"][0]["translation"].update(shape=PLACEHOLDER),
    "scalar field": lambda d: d.update(iteration=PLACEHOLDER),
}


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(AMPLIFIERS)), st.sampled_from(sorted(PLACES)), st.integers(100_001, 1_500_000))
def test_fuzz_amplification_shapes(amplifier, place, size):
    payload = _with_junk(RECOMPOSITION, PLACES[place], AMPLIFIERS[amplifier](size))
    _rejected_cheaply(payload)


# ---------------------------------------------------------------- semantic bounds: the audit's loose values


def _array(values, dtype="<f8") -> dict:
    array = np.asarray(values, dtype=dtype)
    return {"dtype": array.dtype.str, "shape": list(array.shape), "data": array.tobytes()}


def _rejected(sample, mutate) -> str:
    raw = _raw(sample.stamped("r", "s", 1))
    mutate(raw)
    with pytest.raises(MessageError) as info:
        decode(msgpack.packb(raw, use_bin_type=True))
    return str(info.value)


FAR_POSE = np.eye(4)
FAR_POSE[0, 3] = 2e4


def _tilted(quaternion):
    return lambda d: d["objects"][0]["obb"].update(rotation=_array(quaternion))


@pytest.mark.parametrize("sample, mutate, needle", [
    (NAV_GOAL, lambda d: d.update(version=True), "v1 expected, got bool True"),
    (NAV_GOAL, lambda d: d.update(iteration=2**64 - 1), "NavGoal.iteration: 18446744073709551615 outside [0, 2147483647]"),
    (NAV_GOAL, lambda d: d.update(iteration=2**31), "outside [0, 2147483647]"),
    (NAV_GOAL, lambda d: d.update(seq=2**31), "seq: 2147483648 outside"),
    (NAV_GOAL, lambda d: d.update(stamp=1e300), "stamp: 1e+300 outside [0.0, 4102444800.0]"),
    (NAV_GOAL, lambda d: d.update(stamp=-1.0), "stamp: -1.0 outside"),
    (NAV_GOAL, lambda d: d["target"].update(x=1e308), "NavGoal.target.x: 1e+308 outside [-10000.0, 10000.0]"),
    (NAV_GOAL, lambda d: d["target"].update(y=-1e308), "NavGoal.target.y: -1e+308 outside"),
    (NAV_GOAL, lambda d: d.update(path=_array([[0.0, 0.0], [1e308, 0.0]])), "NavGoal.path: values must lie within ±10000 m"),
    (SAMPLES[1], lambda d: d["T_world_cam"].update(data=np.diag([0.5, 1, 1, 1]).tobytes()), "orthonormal"),
    (SAMPLES[1], lambda d: d["T_world_cam"].update(data=np.diag([2.0, 1, 1, 1]).tobytes()), "within ±1"),
    (SAMPLES[1], lambda d: d["T_world_cam"].update(data=np.eye(4)[::-1].copy().tobytes()), "last row"),
    (SAMPLES[1], lambda d: d["T_world_cam"].update(data=np.diag([-1.0, 1, 1, 1]).tobytes()), "orthonormal and proper"),
    (SAMPLES[1], lambda d: d.update(T_world_cam=_array(FAR_POSE)), "T_world_cam: values must lie within ±10000 m"),
    (RECOMPOSITION, lambda d: d["objects"][0].update(translation=_array([1e5, 0, 0])), "translation: values must lie"),
    (RECOMPOSITION, lambda d: d["objects"][0]["obb"].update(center=_array([0, 0, -1e9])), "obb.center: values must lie"),
    (RECOMPOSITION, _tilted([2.0, 0, 0, 0]), "obb.rotation: a rotation quaternion needs norm 1 ± 0.001, got 2"),
    (RECOMPOSITION, _tilted([0.0, 0, 0, 0]), "got 0"),
    (RECOMPOSITION, _tilted([1e300, 1e300, 0, 0]), "needs norm 1"),
    (RECOMPOSITION, lambda d: d["objects"][0].update(rotation=_array([0.9, 0, 0, 0])), "objects[0].rotation: a rotation"),
    (RECOMPOSITION, lambda d: d["objects"][0]["obb"].update(extents=_array([0.5, 0.0, 0.8])), "obb.extents: values must lie in (0, 10000]"),
    (RECOMPOSITION, lambda d: d["objects"][0]["obb"].update(extents=_array([0.5, -1.0, 0.8])), "obb.extents"),
    (RECOMPOSITION, lambda d: d["objects"][0].update(scale=_array([1.0, 1e6, 1.0])), "scale: values must lie in (0, 10000]"),
    (RECOMPOSITION, lambda d: d["layout"].update(floor=_array([[0, 0], [1e300, 0], [0, 1]])), "layout.floor: values must lie"),
    (RECOMPOSITION, lambda d: d["layout"]["walls"][0].update(p1=_array([0, 2e4])), "walls[0].p1"),
    (RECOMPOSITION, lambda d: d["layout"].update(floor_z=-1e5), "layout.floor_z: -100000.0 outside"),
    (SAMPLES[4], lambda d: d["grid"].update(origin=_array([1e308, 0])), "grid.origin"),
    (SAMPLES[4], lambda d: d["objects"][0].update(points=_array([[0, 0, 3e38]], "<f4")), "objects[0].points"),
    (SAMPLES[4], lambda d: d["objects"][0].update(id=2**40), "objects[0].id"),
    (SAMPLES[0], lambda d: d.update(width=9), "RGBDFrame.width: is 9 but the arrays' W is 8"),
    (SAMPLES[0], lambda d: d.update(height=5), "RGBDFrame.height: is 5 but the arrays' H is 6"),
    (SAMPLES[6], lambda d: d.update(heat_voxels=_array(np.full((3, 3), 1e20), "<f4")), "heat_voxels"),
    (SAMPLES[9], lambda d: d["objects"][0].update(points=_array([[0, 0, -2e4]], "<f4")), "PoseRequest.objects[0].points"),
], ids=lambda value: value if isinstance(value, str) else None)
def test_loose_values_rejected(sample, mutate, needle):
    assert needle in _rejected(sample, mutate)


def test_a_rotated_pose_within_the_tolerance_is_accepted():
    turn = np.array([[1.0, 0, 0, 2.5], [0, 0, -1, -3.0], [0, 1, 0, 1.25], [0, 0, 0, 1]])
    turn[:3, :3] *= 1 + 0.4 * codec.QUATERNION_NORM_TOLERANCE  # a pose written in float32 is off by far less
    frame = dataclasses.replace(SAMPLES[1], T_world_cam=turn)
    np.testing.assert_array_equal(decode(encode(frame)).T_world_cam, turn)


def test_values_at_the_bounds_accepted():
    goal = m.NavGoal(iteration=2**31 - 1, target=m.RobotPose(1e4, -1e4, 0.0), path=np.array([[1e4, -1e4]]))
    goal.stamped("r", "s", 2**31 - 1).header.stamp = 4_102_444_800.0
    back = decode(encode(goal))
    assert back.iteration == 2**31 - 1 and back.header.stamp == 4_102_444_800.0 and back.path[0, 0] == 1e4
    quaternion = np.array([1.0005, 0, 0, 0])
    placed = dataclasses.replace(PLACED, rotation=quaternion)
    assert decode(encode(m.Recomposition(objects=[placed]))).objects[0].rotation[0] == 1.0005


@pytest.mark.parametrize("sample", SAMPLES[:3], ids=lambda s: type(s).__name__)
def test_key_order_does_not_matter(sample):
    raw = _raw(sample.stamped("r", "s", 1))
    reordered = dict(reversed(list(raw.items())))
    assert_same(decode(msgpack.packb(reordered, use_bin_type=True)), sample)


def test_a_frames_arrays_view_the_payload_and_a_bin_is_bounded_by_it():
    """Decoding copies no array (a frame's are megabytes): each is a read-only view of the payload.
    A bin whose length runs past the payload's end is refused by name, not read."""
    frame = m.RGBDFrame(width=6, height=4, color=np.full((4, 6, 3), 7, np.uint8),
                        depth=np.arange(24, dtype=np.uint16).reshape(4, 6))
    payload = encode(frame)
    decoded = decode(payload, m.RGBDFrame)
    whole = np.frombuffer(payload, np.uint8)
    assert np.shares_memory(decoded.depth, whole) and np.shares_memory(decoded.color, whole)
    np.testing.assert_array_equal(decoded.depth, frame.depth)
    assert not decoded.depth.flags.writeable
    depth_bytes = frame.depth.tobytes()
    at = payload.index(depth_bytes) - 1  # the bin 8's length byte just before the data
    assert payload[at] == len(depth_bytes) and payload[at - 1] == 0xC4
    lying = payload[:at] + bytes([255]) + payload[at + 1:]
    with pytest.raises(MessageError, match=r"depth.data.*(payload ends early|needs 48 bytes)"):
        decode(lying, m.RGBDFrame)


def test_an_array_map_written_in_another_order_reads_as_the_encoders():
    """The encoder's own array layout (dtype, shape, data) is read in one step; any other order
    of the three keys, as another language's encoder may write them, reads the same, item by item."""
    frame = m.RGBDFrame(width=300, height=2, color=np.arange(1800, dtype=np.uint8).reshape(2, 300, 3),
                        depth=np.arange(600, dtype=np.uint16).reshape(2, 300))  # a dim past a fixint
    raw = _raw(frame.stamped("r", "s", 1))
    reordered = {key: dict(reversed(list(value.items()))) if isinstance(value, dict) else value
                 for key, value in raw.items()}
    assert list(reordered["depth"]) == ["data", "shape", "dtype"]
    for payload in (encode(frame.stamped("r", "s", 1)), msgpack.packb(reordered, use_bin_type=True)):
        back = decode(payload, m.RGBDFrame)
        np.testing.assert_array_equal(back.depth, frame.depth)
        np.testing.assert_array_equal(back.color, frame.color)
        np.testing.assert_array_equal(back.K, frame.K)
    cut = msgpack.packb(reordered, use_bin_type=True)[:-10]
    with pytest.raises(MessageError, match="ends early"):
        decode(cut, m.RGBDFrame)


@pytest.mark.parametrize("value", [0, 127, 128, 255, 256, 2**16, 2**31 - 1])
def test_every_msgpack_width_of_a_scalar_reads_as_msgpack_reads_it(value):
    """The decoder reads small ints, nil, bools, short strs and float64s itself and leaves every
    other form to msgpack: another language's encoder may pick any width (float32, str8, uint64)."""
    goal = m.NavGoal(iteration=value, target=m.RobotPose(1.5, -2.0, 0.25), path=np.zeros((0, 2)))
    raw = _raw(goal.stamped("robot-with-a-name-past-31-characters", "s", value))
    for single_float in (False, True):
        back = decode(msgpack.packb(raw, use_bin_type=True, use_single_float=single_float), m.NavGoal)
        assert (back.header.seq, back.iteration) == (value, value)
        assert back.header.robot == "robot-with-a-name-past-31-characters" and back.header.scan == "s"
        assert (back.target.x, back.target.y, back.target.yaw) == (1.5, -2.0, 0.25)


@pytest.mark.parametrize("length", [0, 1, 255, 256, 65535, 65536, 1536000])
def test_a_bins_header_is_the_one_msgpack_writes(length):
    header = codec._bin_header(length)
    assert msgpack.packb(bytes(length)) == header + bytes(length)


@pytest.mark.parametrize("width, height", [(1, 1), (64, 2), (640, 480)])
def test_a_frame_is_written_as_msgpack_writes_it(width, height):
    """encode() writes a message's own arrays beside msgpack's packing of the rest (bins of 8, 16
    and 32-bit lengths here): the payload is still the msgpack of one map, type first."""
    rng = np.random.default_rng(width)
    frame = m.RGBDFrame(width=width, height=height, color=rng.integers(0, 255, (height, width, 3), dtype=np.uint8),
                        depth=rng.integers(0, 9000, (height, width), dtype=np.uint16))
    payload = encode(frame.stamped("r", "s", 3))
    raw = msgpack.unpackb(payload, raw=False)
    assert list(raw)[:2] == ["type", "version"] and raw["depth"]["data"] == frame.depth.tobytes()
    assert msgpack.packb(raw, use_bin_type=True) == payload  # msgpack's own bytes for that map
    assert_same(decode(payload), frame)
