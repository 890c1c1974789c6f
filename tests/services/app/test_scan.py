"""``recompose demo`` end to end: a short scan of a small room with every service as a process."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from services.app.scan import OUTPUTS, DemoConfig, run_demo


def _short_demo(tiny_catalog, out):
    config = DemoConfig(out=out, seed=5, max_views=3, renderer="raycast", catalog=tiny_catalog.root,
                        timeout_s=600)
    return run_demo(config)


@pytest.mark.slow
@pytest.mark.ci
def test_short_demo_writes_every_output_with_valid_metrics(tiny_catalog, tmp_path):
    report = _short_demo(tiny_catalog, tmp_path)
    for name in (*OUTPUTS, "report.json", "scene_spec.json", "recompositions.jsonl"):
        assert (tmp_path / name).exists(), name
    assert json.loads((tmp_path / "report.json").read_text()) == report
    assert 1 <= report["views"] <= 3 and report["NBV"] == report["views"] - 1
    for key in ("CA", "PA", "GE"):
        assert 0.0 <= report[key] <= 1.0, key
    assert report["n_gt"] > 0 and report["DC"] >= 0 and report["TC"] > 0 and 0 < report["SC"] < 8
    assert report["PE"] is None or report["PE"] >= 0
    # drifting odometry (the default), corrected: never worse than odometry, and close to the truth
    assert report["odometry"] == "drift" and report["ATE_views"] == report["views"]
    assert report["ATE_m"] <= report["ATE_odometry_m"] + 0.005 and report["ATE_m"] < 0.1
    recomposition = json.loads((tmp_path / "recomposition.json").read_text())
    assert len(recomposition["layout"]["floor"]) >= 3 and recomposition["objects"]
    scene = trimesh.load(tmp_path / "scene.glb")
    assert len([n for n in scene.graph.nodes_geometry if n.startswith("object_")]) == len(recomposition["objects"])
    assert set(report["peak_rss_mb"]) >= {"capture", "fusion", "planner", "recorder"}
    # the planning step replayed on the recorded states chooses the very goals the scan sent
    from common.catalog import Catalog
    from services.planner.counterfactual import replay_counterfactuals
    from services.planner.loop import ScanLoopConfig
    from services.planner.service import catalog_samples

    loop = ScanLoopConfig(max_views=3)
    samples = catalog_samples(Catalog.load(tiny_catalog.root), loop.interest.objects.cad_samples)
    replayed = replay_counterfactuals(tmp_path / "recording.mcap", samples, config=loop)
    assert replayed.states == report["views"] and replayed.replayed == replayed.states
    assert set(replayed.different) == {"no-object-points", "no-relation-points", "explicit-relations"}


@pytest.mark.slow  # two demos; `make test-all` runs it (CI keeps under 20 minutes)
def test_the_same_seed_gives_the_same_views(tiny_catalog, tmp_path):
    first = _short_demo(tiny_catalog, tmp_path / "a")
    second = _short_demo(tiny_catalog, tmp_path / "b")

    assert first["views"] == second["views"]
    np.testing.assert_allclose(first["trajectory"], second["trajectory"], atol=1e-6)
    np.testing.assert_allclose(first["DC"], second["DC"], atol=1e-6)
    for key in ("CA", "PA", "n_pred"):
        assert first[key] == second[key], key


@pytest.mark.slow
def test_sigterm_stops_the_demo_and_its_whole_stack(tiny_catalog, tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    import psutil

    from services.app.registry import EXPERTS
    from services.app.scan import STACK

    command = [sys.executable, "-m", "services.app.cli", "demo", "--catalog", str(tiny_catalog.root),
               "--renderer", "raycast", "--out", str(tmp_path)]
    demo = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "RECOMPOSE_CACHE": str(tmp_path / "cache")})
    try:
        deadline = time.monotonic() + 180
        logs = [tmp_path / "logs" / f"{name}{'-w0' if name in EXPERTS else ''}.log"
                for name in STACK]
        while not all(log.exists() and " started " in log.read_text() for log in logs):
            assert time.monotonic() < deadline and demo.poll() is None, "the demo's stack did not come up"
            time.sleep(0.5)
        services = psutil.Process(demo.pid).children()
        assert len(services) == len(STACK)
        demo.send_signal(signal.SIGTERM)
        code = demo.wait(timeout=30)
    finally:
        if demo.poll() is None:
            demo.kill()
    assert code == 128 + signal.SIGTERM and "stopped by SIGTERM" in demo.stderr.read()
    assert not [p.pid for p in services if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    for log in logs:
        assert " stopping signal=SIGTERM" in log.read_text() and " stopped " in log.read_text(), log.name
