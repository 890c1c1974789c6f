"""Request/reply pairs of the expert RPCs, schema v1 (reference: docs/messages.md).

Workers serve ``recompose/rpc/<service>/<worker>/<method>``; the query payload is the request
message and the reply payload the reply message, both in the wire form of :mod:`common.codec`.
A request the worker cannot serve is answered with an :class:`RpcError` (as a Zenoh error
reply), never with silence. ``preset`` selects an implementation from the worker's registry
("" = the worker's default), so one pool can serve the method and its ablations.
"""

from __future__ import annotations

from dataclasses import field

import numpy as np

from common.codec import MAX_COUNTER, WORLD_BOUND_M, Message, array_field, bounded, message, record
from common.messages import Candidate, InstanceLabel, Layout, PlacedObject
from common.obb import OBB

# ---------------------------------------------------------------- perception: pose


@record
class ObjectScan:
    """One object's partial scan, as sent to pose and retrieval."""

    id: int = bounded(0, 0, MAX_COUNTER)
    """Fusion's instance id of the object."""
    points: np.ndarray = array_field("float32", (None, 3), check="world")
    """Partial cloud (N, 3), world frame (m)."""
    category_scores: dict[str, float] = field(default_factory=dict)
    """Category votes (the category prior)."""


@message
class PoseRequest(Message):
    """Estimate the amodal OBB and shape feature of each object (paper §4.2)."""

    objects: list[ObjectScan] = field(default_factory=list)
    """The objects to pose."""
    floor_z: float = bounded(0.0, -WORLD_BOUND_M, WORLD_BOUND_M)
    """Floor height (m), so floor-standing boxes can extend to it."""
    preset: str = ""
    """Implementation to use ("" = the worker's default)."""


@record
class PoseResult:
    """The pose of one object scan."""

    id: int = bounded(0, 0, MAX_COUNTER)
    """The scan's id."""
    obb: OBB = field(default_factory=OBB)
    """Amodal box of the whole object."""
    feature: np.ndarray = array_field("float32", (None,))
    """Global shape feature (F,)."""


@message
class PoseReply(Message):
    """Answer to a PoseRequest."""

    results: list[PoseResult] = field(default_factory=list)
    """One result per object, in request order."""
    implementation: str = ""
    """Which preset answered (e.g. "classical", "learned")."""


# ---------------------------------------------------------------- perception: relate


@record
class GraphObject:
    """An object node of the scene graph (paper §4.3)."""

    id: int = bounded(0, 0, MAX_COUNTER)
    """Fusion's instance id of the object."""
    category: str = ""
    """Its most voted category."""
    obb: OBB = field(default_factory=OBB)
    """Its box from pose."""
    feature: np.ndarray = array_field("float32", (None,))
    """Its shape feature (F,) from pose."""


@message
class RelateRequest(Message):
    """Refine all OBBs jointly with their relations and predict pairwise correlations."""

    objects: list[GraphObject] = field(default_factory=list)
    """The object nodes."""
    layout: Layout = field(default_factory=Layout)
    """The room layout (empty when the method leaves it out)."""
    preset: str = ""
    """Implementation to use ("" = the worker's default)."""


@message
class RelateReply(Message):
    """Answer to a RelateRequest."""

    obbs: list[OBB] = field(default_factory=list)
    """Refined boxes, in request order."""
    object_ids: np.ndarray = array_field("int64", ("K",))
    """Order of the rows and columns of ``correlation``."""
    correlation: np.ndarray = array_field("float32", ("K", "K"))
    """Pairwise correlation confidence in [0, 1] (rows/cols in ``object_ids`` order)."""
    support: np.ndarray = array_field("int64", (None, 2))
    """(M, 2) support pairs (child id, parent id), parent -1 = floor."""
    implementation: str = ""
    """Which preset answered."""


# ---------------------------------------------------------------- segmentation


@record
class SegmentFrame:
    """One RGB-D frame to segment, at whatever resolution the caller sends (masks come back at it)."""

    K: np.ndarray = array_field("float64", (3, 3), default=np.eye(3))
    """Pinhole intrinsics at this resolution (pixels)."""
    T_world_cam: np.ndarray = array_field("float64", (4, 4), default=np.eye(4), check="rigid_transform")
    """Camera pose, OpenCV axes (the classical segmenter needs gravity for the floor and walls)."""
    color: np.ndarray = array_field("uint8", ("H", "W", 3))
    """RGB, row-major."""
    depth: np.ndarray = array_field("uint16", ("H", "W"))
    """Depth along the optical axis in units of ``depth_scale``; 0 = invalid."""
    depth_scale: float = bounded(0.001, 1e-6, 1.0)
    """Metres per depth unit."""


@message
class SegmentRequest(Message):
    """Instance masks of each frame (paper §3: the segmenter in front of fusion)."""

    frames: list[SegmentFrame] = field(default_factory=list)
    """The frames, segmented independently."""
    preset: str = ""
    """Implementation to use ("" = the worker's default)."""


@record
class FrameMasks:
    """The instances found in one frame."""

    instance_mask: np.ndarray = array_field("int32", ("H", "W"))
    """Per-pixel instance label, 0 = none, at the request frame's resolution."""
    instances: list[InstanceLabel] = field(default_factory=list)
    """Category distribution and score of each label in ``instance_mask``."""


@message
class SegmentReply(Message):
    """Answer to a SegmentRequest."""

    results: list[FrameMasks] = field(default_factory=list)
    """One result per frame, in request order."""
    implementation: str = ""
    """Which preset answered (e.g. "learned", "classical")."""


# ---------------------------------------------------------------- retrieval


@record
class RetrievalQuery:
    """One object to retrieve a CAD model for."""

    scan: ObjectScan = field(default_factory=ObjectScan)
    """The object's partial scan and category votes."""
    obb: OBB = field(default_factory=OBB)
    """The refined box the model must fit."""


@message
class RetrieveRequest(Message):
    """Retrieve and align a catalog model for each object (paper §4.4)."""

    queries: list[RetrievalQuery] = field(default_factory=list)
    """The objects to retrieve for."""
    catalog: str = ""
    """Catalog hash the caller expects ("" = whatever the worker holds)."""
    preset: str = ""
    """Implementation to use ("" = the worker's default)."""


@message
class RetrieveReply(Message):
    """Answer to a RetrieveRequest."""

    objects: list[PlacedObject] = field(default_factory=list)
    """One placement per query, in request order."""
    implementation: str = ""
    """Which preset answered."""


# ---------------------------------------------------------------- diagnostics and errors


@message
class Probe(Message):
    """Diagnostic request every worker answers: echo ``payload`` after a CPU-bound task."""

    payload: bytes = b""
    """Bytes to echo."""
    work_iterations: int = bounded(0, 0, 10**9)
    """Iterations of a fixed single-threaded arithmetic loop (0 = echo only)."""


@message
class ProbeReply(Message):
    """Answer to a Probe."""

    payload: bytes = b""
    """The request's payload."""
    worker: str = ""
    """Id of the worker that answered."""
    checksum: int = 0
    """Result of the arithmetic loop, so it cannot be skipped."""


@message
class RpcError(Message):
    """Why a worker could not serve a request (sent as a Zenoh error reply)."""

    code: str = ""
    """"bad_request" (the request did not decode or the worker refused it), "internal" (the
    handler failed), "deadline" (the request was past its caller's deadline: not worked on, or
    stopped; the caller tries another worker) or "unavailable" (a ``fusion/state`` query before the
    first view)."""
    detail: str = ""
    """What went wrong, for people (at most 4000 characters from a worker)."""
    worker: str = ""
    """Id of the worker (or instance) that answered."""


__all__ = [
    "Candidate", "FrameMasks", "GraphObject", "ObjectScan", "PoseReply", "PoseRequest", "PoseResult", "Probe",
    "ProbeReply", "RelateReply", "RelateRequest", "RetrievalQuery", "RetrieveReply",
    "RetrieveRequest", "RpcError", "SegmentFrame", "SegmentReply", "SegmentRequest",
]
