"""The recorder service: records its robot's topics and writes the scan's outputs (docs/architecture.md).

Everything published under ``recompose/<robot>/`` for this scan goes into ``recording.mcap``
(one channel per topic, msgpack payloads, one schema per message type; flushed every second).
Every Recomposition is kept — in memory and as a line of ``recompositions.jsonl`` — for
accuracy-versus-views curves. On ScanDone it closes the MCAP and writes ``scene.glb``,
``topdown.png`` and, last, ``recomposition.json`` into ``out_dir`` (each atomically: a file that
exists is complete), then records nothing more. A recorder restarted mid-scan keeps the lines of
this scan already in ``recompositions.jsonl`` and moves the earlier MCAP aside.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common import keys
from common.atomic import write_atomic
from common.catalog import Catalog, CatalogNotFound
from common.codec import MessageError, decode
from common.config import service_config
from common.logs import event
from common.messages import NavGoal, Recomposition, ScanDone, SceneState, ViewDone
from common.runtime import Service
from services.recorder.exports import (
    iteration_json,
    recomposition_file,
    recomposition_from_json,
    scene_glb,
)
from services.recorder.recording import McapRecording
from services.recorder.topdown import topdown_png

RECORDING = "recording.mcap"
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


def earlier_iterations(path: Path, scan: str) -> list[dict[str, Any]]:
    """The lines of ``path`` (recompositions.jsonl) recorded for ``scan``; [] when it is another scan's."""
    if not path.is_file():
        return []
    lines = []
    for text in path.read_text().splitlines():
        try:
            record = json.loads(text)
        except json.JSONDecodeError:
            continue  # a line cut short by a crash
        if record.get("scan") != scan:
            return []
        lines.append(record)
    return lines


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
        self.iterations = earlier_iterations(self.out / ITERATIONS, self.scan)
        if self.iterations and (self.out / RECORDING).exists():
            aside = self.out / f"recording.{len(list(self.out.glob('recording.*.mcap')))}.mcap"
            (self.out / RECORDING).rename(aside)
            event(self.log, logging.WARNING, "resuming a scan; earlier recording moved", to=str(aside))
        self.iteration_file = open(self.out / ITERATIONS, "a" if self.iterations else "w")  # noqa: SIM115
        self.recording = McapRecording(self.out / RECORDING)
        self.grid = None
        self.recomposition: Recomposition | None = None
        self.goals: list[NavGoal] = []
        self.views: list[ViewDone] = []
        self.finished = False
        self.handlers = {Recomposition: self.on_recomposition, SceneState: self.on_state, NavGoal: self.goals.append,
                         ViewDone: self.views.append, ScanDone: self.on_done}
        self.subscribe_raw(keys.topic(self.robot, "**"), self.on_raw, capacity=256)
        self.every(self.config.flush_period_s, self.recording.flush)
        event(self.log, logging.INFO, "recording", path=str(self.out / RECORDING))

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
        self.recording.write(key, msg, payload)
        self.counters["recorded"] += 1
        handler = self.handlers.get(type(msg))
        if handler is not None:
            handler(msg)

    def on_state(self, state: SceneState) -> None:
        self.grid = state.grid

    def on_recomposition(self, recomposition: Recomposition) -> None:
        self.recomposition = recomposition
        record = iteration_json(recomposition)
        self.iterations.append(record)
        self.iteration_file.write(json.dumps(record) + "\n")
        self.iteration_file.flush()

    def on_done(self, done: ScanDone) -> None:
        """Close the recording and write the scene outputs (recomposition.json last)."""
        self.finished = True
        self.recording.close()
        self.iteration_file.close()
        if self.recomposition is not None:
            recomposition = self.recomposition
        elif self.iterations:
            recomposition = recomposition_from_json(self.iterations[-1])
        else:
            recomposition = Recomposition()
        write_atomic(self.out / "scene.glb", scene_glb(recomposition, self.catalog))
        write_atomic(self.out / "topdown.png", topdown_png(self.grid, recomposition, self.goals, self.views))
        write_atomic(self.out / "recomposition.json", recomposition_file(recomposition))
        event(self.log, logging.INFO, "scan outputs written", out=str(self.out), reason=done.reason,
              iterations=done.iterations, objects=len(recomposition.objects), messages=self.recording.messages)

    def on_stop(self) -> None:
        if hasattr(self, "recording") and not self.finished:
            self.recording.close()
            self.iteration_file.close()
