"""``recompose view`` and ``recompose demo --viewer``: the recording they leave, read back."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from rrd_rows import latest, rrd_rows
from typer.testing import CliRunner

from common import keys
from common.geometry import camera_pose
from common.messages import NavGoal, RGBDFrame, ScanDone
from common.transport import Publisher
from services.app.cli import app


def test_view_saves_the_scan_it_watched_and_exits_when_it_is_done(router, client, tmp_path):
    path = tmp_path / "live.rrd"

    def publish() -> None:
        time.sleep(2.0)  # the viewer's subscriptions reach the router
        for topic, msg in ((keys.NAV_GOAL, NavGoal(iteration=0, path=np.zeros((0, 2)))),
                           (keys.RGBD, RGBDFrame(width=8, height=6, T_world_cam=camera_pose(np.array([1.0, 2.0, 1.2]), 0.0, 0.0),
                                                 color=np.zeros((6, 8, 3), np.uint8), depth=np.ones((6, 8), np.uint16))),
                           (keys.SCAN_DONE, ScanDone(iterations=1, reason="view budget spent"))):
            Publisher(client, keys.topic("r7", topic), "r7", "s9", large=True).put(msg)
            time.sleep(0.1)

    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    publisher = threading.Thread(target=publish)
    publisher.start()
    try:
        result = CliRunner().invoke(app, ["view", "--connect", router.endpoint, "--robot", "r7", "--save", str(path),
                                          "--exit-on-done", "--catalog", str(tmp_path)])
    finally:
        publisher.join()
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    assert result.exit_code == 0, result.output
    assert "logged 3" in result.output
    rows = rrd_rows(path)
    np.testing.assert_allclose(latest(rows, "/world/camera", "Transform3D:translation"), [[1.0, 2.0, 1.2]])
    assert latest(rows, "/events", "TextLog:text") == ["scan done after 1 views: view budget spent"]


def test_view_without_an_output_it_can_use_says_so(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    result = CliRunner().invoke(app, ["view", "--connect", "tcp/127.0.0.1:1", "--timeout", "0.1"])
    assert result.exit_code == 1 and "no display for the native viewer" in result.output


@pytest.mark.slow
def test_demo_with_the_viewer_records_every_placed_model_at_its_pose(tiny_catalog, tmp_path):
    command = [sys.executable, "-m", "services.app.cli", "demo", "--seed", "5", "--max-views", "2", "--renderer",
               "raycast", "--catalog", str(tiny_catalog.root), "--out", str(tmp_path), "--viewer", "--viewer-show", "file"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "scan.rrd" in done.stderr
    rows = rrd_rows(tmp_path / "scan.rrd")
    placed = json.loads((tmp_path / "recomposition.json").read_text())["objects"]
    assert placed
    for obj in placed:
        entity = f"/world/recomposition/{obj['id']}"
        np.testing.assert_allclose(latest(rows, entity, "Boxes3D:centers"), [obj["translation"]], atol=1e-6)
        assert latest(rows, entity, "Boxes3D:labels") == [f"{obj['category']} #{obj['id']}"]
    assert latest(rows, "/world/camera", "Pinhole:resolution") is not None
    assert latest(rows, "/world/robot/views", "Points3D:labels")
