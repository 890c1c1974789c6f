"""``recompose sim record`` and ``recompose scan-file`` end to end: a simulated scan written as a
real RealSense recording, played back through the whole stack, and recordings that cannot play."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from services.app.scan import DemoConfig
from services.app.scan_file import ScanFileConfig, run_scan_file
from services.app.sim_record import record_session
from services.capture.realsense import RealSensePlayback
from services.capture.recordings.session import SessionRecording


@pytest.mark.slow  # two scans; `make test-all` runs it (CI keeps under 20 minutes with the unit tests of each part)
@pytest.mark.timeout(900)
def test_scan_file_of_a_recorded_scan_matches_the_demo(tiny_catalog, tmp_path):
    demo = DemoConfig(out=tmp_path / "demo", seed=5, max_views=4, renderer="raycast", catalog=tiny_catalog.root,
                      timeout_s=600)
    recorded = record_session(demo, tmp_path / "session.db3")
    # every frame of the scan, those taken on the way included, with the drifting odometry's poses
    assert recorded.frames > recorded.demo["views"] and recorded.odometry == tmp_path / "session.tum"
    scanned = list(SessionRecording(tmp_path / "demo" / "recording.mcap").frames())
    played = list(RealSensePlayback(recorded.recording).frames())  # pyrealsense2's own playback
    assert len(played) == len(scanned) == recorded.frames
    for frame, back in zip(scanned, played, strict=True):
        np.testing.assert_array_equal(back.color, frame.color)
        assert np.abs(back.depth.astype(int) - frame.depth).max() <= 1
        np.testing.assert_allclose(back.K, frame.K, rtol=1e-6)
        assert back.depth_scale == frame.depth_scale
    report = run_scan_file(ScanFileConfig(recording=recorded.recording, odometry=recorded.odometry,
                                          scene=tmp_path / "demo" / "scene_spec.json", out=tmp_path / "file",
                                          catalog=tiny_catalog.root, timeout_s=600))
    assert report["done_reason"] == "the recording ended"
    assert recorded.demo["views"] <= report["views"] <= recorded.frames  # frames 0.4 m apart: most are views
    for key in ("CA", "PA"):
        assert abs(report[key] - recorded.demo[key]) <= 0.1, (key, report[key], recorded.demo[key])
    for name in ("recomposition.json", "scene.glb", "topdown.png", "recording.mcap", "report.json"):
        assert (tmp_path / "file" / name).exists(), name


def _scan_file(*args: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.app.cli", "scan-file", *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd, env={**os.environ, "COLUMNS": "200"})


def test_recordings_that_cannot_play_fail_before_any_service_starts(tmp_path):
    (tmp_path / "odom.tum").write_text("0 0 0 0 0 0 0 1\n")
    (tmp_path / "foreign.db3").write_bytes(os.urandom(4096))
    foreign = _scan_file(str(tmp_path / "foreign.db3"), "--odometry", str(tmp_path / "odom.tum"),
                         "--out", str(tmp_path / "a"), cwd=tmp_path)
    assert foreign.returncode == 1 and "not a readable RealSense recording" in foreign.stderr
    poseless = _scan_file(str(tmp_path / "foreign.db3"), "--out", str(tmp_path / "b"), cwd=tmp_path)
    assert poseless.returncode == 1 and "carries no camera poses" in poseless.stderr
    (tmp_path / "cut.sens").write_bytes(b"\x04\x00\x00\x00" + b"\x00" * 20)
    cut = _scan_file(str(tmp_path / "cut.sens"), "--out", str(tmp_path / "c"), cwd=tmp_path)
    assert cut.returncode == 1 and "cut.sens" in cut.stderr
    assert not (tmp_path / "a" / "logs").exists()  # refused before any service started
