"""Tests of services/app/cli/replay.py: ``recompose replay`` re-publishes a recording onto a router."""

from __future__ import annotations

import threading
import time

import numpy as np
from typer.testing import CliRunner

from common.codec import encode
from common.messages import NavGoal
from services.app.cli import app
from services.recorder.recording import McapRecording


def test_replay_publishes_onto_the_given_router(tmp_path, router, client):
    path = tmp_path / "recording.mcap"
    recording = McapRecording(path)
    recording.add_metadata("recompose", {"robot": "r1", "scan": "s1"})
    payloads = []
    for iteration in range(3):
        goal = NavGoal(iteration=iteration, path=np.zeros((0, 2))).stamped("r1", "s1", iteration)
        payloads.append(encode(goal))
        recording.write("recompose/r1/nav/goal", goal, payloads[-1])
    recording.close()
    received, lock = [], threading.Lock()

    def on_sample(sample):
        with lock:
            received.append(sample.payload.to_bytes())

    client.declare_subscriber("recompose/r1/**", on_sample)
    time.sleep(0.5)  # let the subscription reach the router
    result = CliRunner().invoke(app, ["replay", str(path), "--connect", router.endpoint, "--speed", "inf"])
    assert result.exit_code == 0, result.output
    assert "robot r1, scan s1" in result.output and "3 messages re-published" in result.output
    deadline = time.monotonic() + 10
    while len(received) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert received == payloads


def _said(output: str) -> str:
    """What a CLI error box says, its frame and line wraps (the terminal's width) taken out."""
    return " ".join(output.replace("│", " ").split())


def test_replay_refuses_what_it_cannot_replay(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording")
    result = CliRunner().invoke(app, ["replay", str(text), "--connect", "tcp/127.0.0.1:9"])
    assert result.exit_code == 2 and "not an MCAP file" in _said(result.output), result.output
    result = CliRunner().invoke(app, ["replay", str(text), "--speed", "0"])
    assert result.exit_code == 2 and "speed > 0" in _said(result.output), result.output
