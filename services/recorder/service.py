"""The recorder service: records its robot's topics and writes the scan's outputs (docs/architecture.md).

Everything published under ``recompose/<robot>/`` for this scan goes into ``recording.mcap``
(a recorder restarted mid-scan writes the next segment, ``recording.1.mcap``…: see
services.recorder.recording; one channel per topic, msgpack payloads, one schema per message type; flushed every second),
and beside those raw channels what Foxglove shows of them (services.recorder.foxglove: images,
clouds, grid, scene, transforms under ``/foxglove/<robot>/``). The file opens with the scan's
identity as a ``recompose`` metadata record and the deployment config this process read as an
attachment; on ScanDone it gets a ``recompose.scan_done`` record and the final
``recomposition.json`` and ``topdown.png`` as attachments. The recorder reads no ground truth:
it records what is published, and the config as given (file paths in it, e.g. a simulated
scene's, are names, not contents).

Every Recomposition is kept — in memory and as a line of ``recompositions.jsonl`` — for
accuracy-versus-views curves. On ScanDone it closes the MCAP and writes ``scene.glb``,
``topdown.png`` and, last, ``recomposition.json`` into ``out_dir`` (each atomically: a file that
exists is complete), then records nothing more. The ScanDone message may be lost (a router
restart, a reconnect), so the recorder also asks the planner for it every
``scan_end_query_period_s`` until it has it, and handles an answer like the message. So may the
scan's final Recomposition, published just before: on a ScanDone whose final iteration
(``iterations - 1``) it holds no recomposition of, the recorder asks the planner for its latest one
(every ``scan_end_query_timeout_s``, for ``final_recomposition_wait_s`` at most), records it as the
published message would have been, and only then writes the outputs — with the latest it holds
when none came. A recorder restarted mid-scan keeps the lines of
this scan already in ``recompositions.jsonl`` and the segments already written, and records the next.
"""

from __future__ import annotations

import importlib.metadata
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common import keys, schema
from common.atomic import write_atomic
from common.catalog import Catalog, CatalogNotFound
from common.codec import Message, MessageError, decode
from common.config import DeploymentConfig, service_config, to_dict
from common.logs import event
from common.messages import NavGoal, Recomposition, ScanDone, SceneState, ViewDone
from common.runtime import Service
from services.recorder.exports import (
    iteration_json,
    recomposition_file,
    recomposition_from_json,
    scene_glb,
)
from services.recorder.foxglove import FoxgloveConfig, foxglove_messages
from services.recorder.recording import (
    FIRST_SEGMENT,
    SCAN_METADATA,
    McapRecording,
    recorded_messages,
    recording_identity,
    segment_path,
    segment_paths,
)
from services.recorder.spool import SpooledFile
from services.recorder.topdown import topdown_png

ITERATIONS = "recompositions.jsonl"


@dataclass
class RecorderConfig:
    """The recorder's config section."""

    out_dir: str = "out/recording"
    """Where recording.mcap, recompositions.jsonl, scene.glb, topdown.png and recomposition.json go."""
    catalog: str = ""
    """CAD catalog root for scene.glb's models ("" = the default cache dir; boxes when absent)."""
    flush_period_s: float = 1.0
    """The MCAP is flushed to disk this often, seconds (what a crash can lose)."""
    scan_end_query_period_s: float = 5.0
    """While the scan runs, the planner is asked for the scan's end this often, seconds: a ScanDone
    lost on the way (a router restart, a reconnect) ends the recording all the same."""
    scan_end_query_timeout_s: float = 2.0
    """How long one such query waits for the planner's answer, seconds (it does not block the loop);
    also how often the scan's final recomposition is asked for (see final_recomposition_wait_s)."""
    final_recomposition_wait_s: float = 10.0
    """On a ScanDone that came before the recomposition of the scan's final iteration (that message
    lost: a router restart), how long the planner is asked for it before the outputs are written
    with the latest recomposition held, seconds."""
    foxglove: FoxgloveConfig = field(default_factory=FoxgloveConfig)
    """The Foxglove channels written beside the raw ones (docs/recordings.md)."""


def scan_identity(deployment: DeploymentConfig) -> dict[str, str]:
    """The ``recompose`` metadata record of a recording: robot, scan, the recompose version, when the
    recording started (UTC, ISO 8601) and the message schema versions (JSON), all as strings."""
    try:
        version = importlib.metadata.version("recompose")
    except importlib.metadata.PackageNotFoundError:  # run from a source tree that was never installed
        version = "unknown"
    return {"robot": deployment.robot, "scan": deployment.scan, "recompose_version": version,
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "message_versions": json.dumps(schema.versions(), sort_keys=True)}


def earlier_iterations(path: Path, scan: str) -> tuple[list[dict[str, Any]], int]:
    """The lines of ``path`` (recompositions.jsonl) recorded for ``scan`` ([] when it is another
    scan's), and how many lines could not be read (cut short by a crash, damaged on disk)."""
    if not path.is_file():
        return [], 0
    lines, unreadable = [], 0
    for text in path.read_text(errors="replace").splitlines():
        try:
            record = json.loads(text)
            if not isinstance(record, dict) or "iteration" not in record:
                raise ValueError("not a recomposition line")
        except ValueError:
            unreadable += 1
            continue
        if record.get("scan") != scan:
            return [], 0
        lines.append(record)
    return lines, unreadable


def recorded_iterations(first: Path, scan: str) -> list[dict[str, Any]]:
    """The recompositions.jsonl lines of every Recomposition of ``scan`` the recording starting at
    ``first`` holds (its other copy), one per iteration (the latest), in order."""
    by_iteration: dict[int, dict[str, Any]] = {}
    if not first.is_file():
        return []
    for recorded in recorded_messages(first):
        if recorded.type_name != Recomposition.__name__:
            continue
        try:
            recomposition = decode(recorded.payload, Recomposition)
        except MessageError:
            continue
        if recomposition.header.scan == scan:
            by_iteration[recomposition.iteration] = iteration_json(recomposition)
    return [by_iteration[k] for k in sorted(by_iteration)]


class RecorderService(Service):
    """Per-robot MCAP recording and final scene export."""

    name = "recorder"
    per_robot = True

    def configure(self) -> None:
        self.config = service_config(self.deployment, "recorder", RecorderConfig)
        self.out = Path(self.config.out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        try:
            self.catalog: Catalog | None = Catalog.load(Path(self.config.catalog) if self.config.catalog else None)
        except CatalogNotFound as exc:
            self.catalog = None
            event(self.log, logging.WARNING, "no catalog: scene.glb will show boxes", error=str(exc))
        self.iterations = self.restore_iterations()
        self.iteration_file = SpooledFile(self.out / ITERATIONS, append=bool(self.iterations))
        self._disk_failing = False
        """The last write to disk failed (see :meth:`write_out`)."""
        self._outputs_due: tuple[bytes, bytes, bytes] | None = None
        """The scan outputs (scene.glb, topdown.png, recomposition.json) still to be written."""
        self.recording = McapRecording(self.next_segment())
        self.recording.add_metadata(SCAN_METADATA, scan_identity(self.deployment))
        self.recording.add_attachment("deployment.json", "application/json",
                                      json.dumps(to_dict(self.deployment), indent=1, sort_keys=True).encode())
        self.grid = None
        self.recomposition: Recomposition | None = None
        self.goals: list[NavGoal] = []
        self.views: list[ViewDone] = []
        self.done: ScanDone | None = None
        """The scan's end once it came (its outputs wait for the final recomposition, see :meth:`on_done`)."""
        self.final_deadline: float | None = None
        """While the outputs wait for the final recomposition: until when (time.monotonic())."""
        self._final_asked = 0.0
        """When the planner was last asked for its latest recomposition (time.monotonic())."""
        self.finished = False
        """The outputs are written: nothing more is recorded."""
        self.handlers = {Recomposition: self.on_recomposition, SceneState: self.on_state, NavGoal: self.goals.append,
                         ViewDone: self.views.append, ScanDone: self.on_done}
        self.subscribe_raw(keys.topic(self.robot, "**"), self.on_raw, capacity=256)
        self.every(self.config.flush_period_s, self.write_out)
        self.every(self.config.scan_end_query_period_s, self.ask_for_scan_end)
        self.every(0.25, self.wait_for_final_recomposition)  # it asks on its own schedule: see there
        event(self.log, logging.INFO, "recording", path=str(self.recording.path))

    def restore_iterations(self) -> list[dict[str, Any]]:
        """This scan's recompositions so far: recompositions.jsonl's lines — or, when some of them
        cannot be read, the recording's own copy of them (its segments), with a warning, when that
        holds more — rewritten so the file is whole again."""
        path = self.out / ITERATIONS
        lines, unreadable = earlier_iterations(path, self.scan)
        if not unreadable:
            return lines
        recorded = recorded_iterations(self.out / FIRST_SEGMENT, self.scan)
        self.counters["checkpoint_fallbacks"] += 1
        if len(recorded) > len(lines):
            lines = recorded
        write_atomic(path, "".join(json.dumps(line) + "\n" for line in lines).encode())
        event(self.log, logging.WARNING, f"{ITERATIONS} had unreadable lines: rebuilt", unreadable=unreadable,
              iterations=len(lines), source="the recording" if lines is recorded else ITERATIONS)
        return lines

    def next_segment(self) -> Path:
        """Where to record: the next segment of this scan's recording when ``out_dir`` holds one
        (a restarted recorder leaves what it wrote as it was), else ``recording.mcap``, with the
        later segments of another scan's recording removed (readers would take them as this one's)."""
        first = self.out / FIRST_SEGMENT
        segments = segment_paths(first)
        if segments and recording_identity(first).get("scan") == self.scan:
            path = segment_path(first, len(segments))
            event(self.log, logging.WARNING, "resuming a scan: recording its next segment", path=str(path),
                  earlier_segments=len(segments))
            return path
        for stale in segments[1:]:
            stale.unlink()
            event(self.log, logging.INFO, "removed a segment of another scan's recording", path=str(stale))
        return first

    def on_raw(self, key: str, payload: bytes) -> None:
        if self.finished:
            self.counters["after_done"] += 1
            return
        try:
            msg = decode(payload)
        except MessageError as exc:
            self.counters["rejected"] += 1
            event(self.log, logging.WARNING, "rejected message", key=key, error=str(exc))
            return
        if msg.header.scan != self.scan:
            self.counters["stale"] += 1
            return
        log_time_ns = self.recording.write(key, msg, payload)
        self.counters["recorded"] += 1
        self.draw(msg, log_time_ns)
        handler = self.handlers.get(type(msg))
        if handler is not None:
            handler(msg)

    def ask_for_scan_end(self) -> None:
        """Ask the planner for the scan's end (it serves its ScanDone once sent); an answer is
        recorded and handled as the published message would be, and is counted."""
        if self.done is None:
            self.ask_raw(keys.SCAN_DONE, self.on_scan_end_answer, timeout_s=self.config.scan_end_query_timeout_s)

    def on_scan_end_answer(self, key: str, payload: bytes) -> None:
        if self.done is not None:  # an answer to an earlier query, once the end is known
            return
        self.on_raw(key, payload)
        if self.done is not None:
            self.counters["scan_end_queried"] += 1
            event(self.log, logging.WARNING, "the scan's end came by query (its message was lost)")

    def latest_iteration(self) -> int:
        """The latest iteration of this scan a recomposition is held of (-1: none)."""
        return max((int(line["iteration"]) for line in self.iterations), default=-1)

    def holds_final_recomposition(self) -> bool:
        """Whether the recomposition of the scan's final iteration is in (the scan has ended)."""
        return self.done is not None and self.latest_iteration() >= self.done.iterations - 1

    def wait_for_final_recomposition(self) -> None:
        """While the outputs wait for the scan's final recomposition: ask the planner for its latest
        one every ``scan_end_query_timeout_s``; past ``final_recomposition_wait_s`` write the outputs
        with the latest held."""
        if self.final_deadline is None or self.finished:
            return
        now = time.monotonic()
        if now >= self.final_deadline:
            self.counters["final_recomposition_missing"] += 1
            event(self.log, logging.WARNING, "the scan's final recomposition never came: writing the outputs "
                  "with the latest held", final=self.done.iterations - 1, latest=self.latest_iteration())
            self.write_outputs()
        elif now - self._final_asked >= self.config.scan_end_query_timeout_s:
            self._final_asked = now
            self.ask_raw(keys.RECOMPOSITION, self.on_recomposition_answer,
                         timeout_s=self.config.scan_end_query_timeout_s)

    def on_recomposition_answer(self, key: str, payload: bytes) -> None:
        """The planner's latest Recomposition, asked for while the outputs wait: recorded and kept
        as the published message would have been when it is later than what is held."""
        if self.finished:
            return
        try:
            recomposition = decode(payload, Recomposition)
        except MessageError as exc:
            self.counters["rejected"] += 1
            event(self.log, logging.WARNING, "rejected recomposition answer", key=key, error=str(exc))
            return
        if recomposition.header.scan != self.scan or recomposition.iteration <= self.latest_iteration():
            return
        self.counters["final_recomposition_queried"] += 1
        event(self.log, logging.WARNING, "the scan's final recomposition came by query (its message was lost)",
              iteration=recomposition.iteration)
        self.on_raw(key, payload)

    def draw(self, msg: Message, log_time_ns: int) -> None:
        """Write the Foxglove channels of ``msg`` at the raw message's log time; a message they cannot
        draw is counted and logged, and the raw recording and the scan outputs go on."""
        try:
            drawn = foxglove_messages(self.robot, msg, self.config.foxglove)
        except ValueError as exc:
            self.counters["foxglove_rejected"] += 1
            event(self.log, logging.WARNING, "not drawn for Foxglove", type=type(msg).__name__, error=str(exc))
            return
        for topic, message in drawn:
            self.recording.write_protobuf(topic, message, log_time_ns=log_time_ns,
                                          publish_time_ns=int(msg.header.stamp * 1e9))
        self.counters["foxglove"] += len(drawn)

    def on_state(self, state: SceneState) -> None:
        self.grid = state.grid

    def on_recomposition(self, recomposition: Recomposition) -> None:
        self.recomposition = recomposition
        record = iteration_json(recomposition)
        self.iterations.append(record)
        self.iteration_file.write((json.dumps(record) + "\n").encode())
        self.write_out()
        if self.final_deadline is not None and self.holds_final_recomposition():
            self.write_outputs()

    def on_done(self, done: ScanDone) -> None:
        """The scan's end (the first copy: the message, or the planner's answer): the outputs are
        written now when the recomposition of its final iteration is in, else once it is
        (:meth:`wait_for_final_recomposition`)."""
        if self.done is not None:
            return
        self.done = done
        if self.holds_final_recomposition():
            self.write_outputs()
            return
        event(self.log, logging.WARNING, "the scan ended before its final recomposition came: asking the planner",
              final=done.iterations - 1, latest=self.latest_iteration())
        self.final_deadline = time.monotonic() + self.config.final_recomposition_wait_s
        self.wait_for_final_recomposition()

    def write_outputs(self) -> None:
        """Close the recording (the outcome as metadata, recomposition.json and topdown.png as
        attachments) and write the scene outputs (recomposition.json last)."""
        done = self.done
        self.finished = True
        self.final_deadline = None
        if self.recomposition is not None:
            recomposition = self.recomposition
        elif self.iterations:
            recomposition = recomposition_from_json(self.iterations[-1])
        else:
            recomposition = Recomposition()
        try:  # the recording is closed whatever happens, so it keeps its summary
            topdown = topdown_png(self.grid, recomposition, self.goals, self.views)
            final = recomposition_file(recomposition)
            self._outputs_due = (scene_glb(recomposition, self.catalog), topdown, final)
            try:
                self.recording.add_metadata(f"{SCAN_METADATA}.scan_done", {
                    "iterations": str(done.iterations), "reason": done.reason,
                    "objects": str(len(recomposition.objects)), "raw_messages": str(self.recording.messages),
                    "foxglove_messages": str(self.recording.foxglove_messages)})
                self.recording.add_attachment("recomposition.json", "application/json", final)
                self.recording.add_attachment("topdown.png", "image/png", topdown)
            except OSError:
                pass  # recorded in memory all the same: write_out writes it once the disk takes it
        finally:
            self.write_out()
        if self._outputs_due is None:
            event(self.log, logging.INFO, "scan outputs written", out=str(self.out), reason=done.reason,
                  iterations=done.iterations, objects=len(recomposition.objects), messages=self.recording.messages)

    def write_out(self) -> None:
        """Put on disk what is recorded (the MCAP, recompositions.jsonl) and, once the scan is done,
        close them and write the outputs (recomposition.json last). A disk that refuses (full) loses
        nothing: what it refused stays in memory (services.recorder.spool), the failure is logged
        and counted once per outage (``write_failures``), and each flush period tries again until
        it succeeds (``writes_recovered``)."""
        try:
            if self.finished:
                self.recording.close()
                self.iteration_file.close()
            else:
                self.recording.flush()
                self.iteration_file.flush()
            if self._outputs_due is not None:
                glb, topdown, final = self._outputs_due
                write_atomic(self.out / "scene.glb", glb)
                write_atomic(self.out / "topdown.png", topdown)
                write_atomic(self.out / "recomposition.json", final)
                self._outputs_due = None
        except OSError as exc:
            if not self._disk_failing:
                self._disk_failing = True
                self.counters["write_failures"] += 1
                event(self.log, logging.ERROR, "cannot write to disk: keeping the recording in memory and "
                      "trying again", out=str(self.out), error=str(exc),
                      pending_bytes=self.recording.pending_bytes + self.iteration_file.pending_bytes)
            return
        if self._disk_failing:
            self._disk_failing = False
            self.counters["writes_recovered"] += 1
            event(self.log, logging.WARNING, "written to disk again: nothing was lost", out=str(self.out))

    def on_stop(self) -> None:
        if hasattr(self, "recording"):
            if self.done is not None and not self.finished:  # stopped while the final recomposition was awaited
                self.write_outputs()
            self.finished = True
            self.write_out()
