"""Where the live viewer's recording goes: a ``.rrd`` file, the native viewer, the web viewer.

One rerun recording streams to every output asked for at once. The file needs no display (a
headless machine, or a demo's ``scan.rrd``); the native viewer is spawned as its own process; the
web viewer is served by this process over HTTP on loopback, its page connecting to a gRPC server
also on loopback (reach it from elsewhere through an SSH tunnel, docs/viewer.md). Every output
starts with the same layout: the 3D scene, the camera's colour and depth, and the text log.
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import rerun as rr
import rerun.blueprint as rrb

from services.app.launcher import free_port
from services.app.viewer.entities import CAMERA, COLOUR, DEPTH, EVENTS, WORLD

log = logging.getLogger(__name__)

APPLICATION = "recompose"
"""The rerun application id of every scan's recording."""


@dataclass
class Outputs:
    """Where a recording goes (at least one)."""

    save: Path | None = None
    """Write the recording to this ``.rrd`` file."""
    spawn: bool = False
    """Spawn the native rerun viewer (needs a display) and stream to it."""
    web: bool = False
    """Serve rerun's web viewer on loopback and stream to it."""


def viewer_executable() -> str:
    """The native viewer's program: ``rerun`` on PATH, else the one installed beside this Python
    (a virtual environment's ``bin``, which is not on PATH unless it is activated)."""
    return shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))


def layout() -> rrb.Blueprint:
    """The viewer's starting layout: the scene in 3D beside the camera's colour, depth and the text log."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="scan", origin=WORLD),
            rrb.Vertical(rrb.Spatial2DView(name="colour", origin=CAMERA, contents=[f"+ {COLOUR}"]),
                         rrb.Spatial2DView(name="depth", origin=CAMERA, contents=[f"+ {DEPTH}"]),
                         rrb.TextLogView(name="events", origin=EVENTS)),
            column_shares=[3, 1]),
        collapse_panels=True)


def open_recording(outputs: Outputs, name: str) -> tuple[rr.RecordingStream, list[str]]:
    """A recording named ``name`` streaming to every output of ``outputs``, and one line per
    output saying where to look (the web viewer's URL among them).

    Raises ValueError when ``outputs`` names none, or the native viewer on a Linux machine without
    a display (it would fail to open its window, after the scan has begun).
    """
    if outputs.save is None and not outputs.spawn and not outputs.web:
        raise ValueError("the viewer needs an output: a file to save to, the native viewer or the web viewer")
    if outputs.spawn and sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                                   or os.environ.get("WAYLAND_DISPLAY")):
        raise ValueError("no display for the native viewer (DISPLAY and WAYLAND_DISPLAY are unset): "
                         "serve the web viewer or save to a file instead")
    recording = rr.RecordingStream(APPLICATION)
    sinks: list = []
    where: list[str] = []
    if outputs.save is not None:
        Path(outputs.save).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(outputs.save))
        where.append(f"recording to {outputs.save} (open it with: rerun {outputs.save})")
    if outputs.spawn:
        port = free_port()
        rr.spawn(port=port, connect=False, hide_welcome_screen=True, recording=recording,
                 executable_path=viewer_executable())
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
        where.append(f"native viewer spawned (port {port})")
    if outputs.web:
        server = rr.GrpcServerSink(bind_ip="127.0.0.1", port=free_port())
        sinks.append(server)
        web_port = free_port()
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=server.uri)
        where.append(f"web viewer: http://127.0.0.1:{web_port}/?url={quote(server.uri, safe='')}")
    recording.set_sinks(*sinks, default_blueprint=layout())
    recording.send_recording_name(name)
    return recording, where


def close_recording(recording: rr.RecordingStream, flush_timeout_s: float = 10.0) -> None:
    """Flush everything logged to the outputs and end them (a file gets its footer). A live
    viewer that cannot be reached (closed, or a spawned one that found no display) is logged, not
    raised: what went to the other outputs is kept."""
    try:
        recording.flush(timeout_sec=flush_timeout_s)
    except RuntimeError as error:
        log.warning("viewer: not every output took the whole recording: %s", error)
    recording.disconnect()
