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
    recomposition = json.loads((tmp_path / "recomposition.json").read_text())
    assert len(recomposition["layout"]["floor"]) >= 3 and recomposition["objects"]
    scene = trimesh.load(tmp_path / "scene.glb")
    assert len([n for n in scene.graph.nodes_geometry if n.startswith("object_")]) == len(recomposition["objects"])
    assert set(report["peak_rss_mb"]) >= {"capture", "fusion", "planner", "recorder"}


@pytest.mark.slow
@pytest.mark.ci
def test_the_same_seed_gives_the_same_views(tiny_catalog, tmp_path):
    first = _short_demo(tiny_catalog, tmp_path / "a")
    second = _short_demo(tiny_catalog, tmp_path / "b")

    assert first["views"] == second["views"]
    np.testing.assert_allclose(first["trajectory"], second["trajectory"], atol=1e-6)
    np.testing.assert_allclose(first["DC"], second["DC"], atol=1e-6)
    for key in ("CA", "PA", "n_pred"):
        assert first[key] == second[key], key
