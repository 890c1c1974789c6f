"""``recompose score``: a recomposition file against its room, with the scan report's scorer."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from services.app.cli import app
from sim.rooms import generate_room


@pytest.fixture(scope="module")
def room(tiny_catalog, tmp_path_factory):
    folder = tmp_path_factory.mktemp("score")
    spec = generate_room(1_000_003, tiny_catalog, split="train")
    spec.save(folder / "scene_spec.json")
    return folder, json.loads((folder / "scene_spec.json").read_text())


def _score(folder, prediction, catalog) -> dict:
    (folder / "recomposition.json").write_text(json.dumps(prediction))
    result = CliRunner().invoke(app, ["score", str(folder / "recomposition.json"), str(folder / "scene_spec.json"),
                                      "--catalog", str(catalog.root), "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.output)


def test_the_true_scene_scores_perfectly_and_a_moved_object_loses_its_pose(room, tiny_catalog):
    folder, truth = room
    n = len(truth["objects"])
    perfect = _score(folder, {"objects": truth["objects"]}, tiny_catalog)
    assert (perfect["CA"], perfect["PA"], perfect["n_gt"], perfect["n_pred"]) == (1.0, 1.0, n, n)
    moved = [dict(o) for o in truth["objects"]]
    moved[0]["translation"] = [moved[0]["translation"][0] + 1.0, *moved[0]["translation"][1:]]
    figures = _score(folder, {"objects": moved}, tiny_catalog)
    assert figures["PA"] == pytest.approx((n - 1) / n)


def test_a_malformed_prediction_is_one_clear_error(room, tiny_catalog):
    folder, _ = room
    (folder / "bad.json").write_text(json.dumps({"objects": [{"category": "chair"}]}))
    result = CliRunner().invoke(app, ["score", str(folder / "bad.json"), str(folder / "scene_spec.json"),
                                      "--catalog", str(tiny_catalog.root)])
    assert result.exit_code == 2 and "recomposition.objects[0]" in result.output


def test_the_default_protocol_gives_exactly_the_scan_report_s_figures(room, tiny_catalog):
    """What ``recompose score`` prints is what the scan runner writes to report.json
    (services/app/scan.py: ``recomposition_metrics`` of the recomposition.json against the SceneSpec)."""
    from common.scene_spec import SceneSpec
    from sim.metrics import recomposition_metrics
    from sim.model_geometry import ModelGeometry

    folder, truth = room
    rng = np.random.default_rng(5)
    moved = [{**o, "translation": (np.asarray(o["translation"]) + rng.normal(0, 0.1, 3)).tolist(),
              "scale": (np.asarray(o["scale"]) * rng.uniform(0.9, 1.1, 3)).tolist()} for o in truth["objects"][1:]]
    printed = _score(folder, {"layout": {}, "objects": moved}, tiny_catalog)
    report = recomposition_metrics(SceneSpec.load(folder / "scene_spec.json"),
                                   json.loads((folder / "recomposition.json").read_text()),
                                   ModelGeometry(tiny_catalog)).to_dict()
    assert printed == json.loads(json.dumps(report))


def test_a_file_of_no_known_format_is_one_clear_error(room, tiny_catalog):
    folder, _ = room
    (folder / "other.json").write_text(json.dumps({"things": []}))
    result = CliRunner().invoke(app, ["score", str(folder / "other.json"), str(folder / "scene_spec.json"),
                                      "--catalog", str(tiny_catalog.root)])
    assert result.exit_code == 2 and "Scan2CAD annotation" in result.output and "Traceback" not in result.output
