"""``recompose export --format scan2cad`` and ``recompose score`` reading Scan2CAD files on either side."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from services.app.cli import app
from sim.rooms import generate_room


@pytest.fixture(scope="module")
def room(tiny_catalog, tmp_path_factory):
    """A room, its truth as a recomposition.json (one object moved 25 cm), and both exported to Scan2CAD."""
    folder = tmp_path_factory.mktemp("scene0042_00")
    spec = generate_room(1_000_004, tiny_catalog, split="train")
    spec.save(folder / "scene_spec.json")
    objects = [dict(o) for o in json.loads((folder / "scene_spec.json").read_text())["objects"]]
    objects[0]["translation"] = [objects[0]["translation"][0] + 0.25, *objects[0]["translation"][1:]]
    (folder / "recomposition.json").write_text(json.dumps({"layout": {}, "objects": objects}))
    for source, out in (("recomposition.json", "pred_s2c.json"), ("scene_spec.json", "gt_s2c.json")):
        result = _run(["export", str(folder / source), "--format", "scan2cad", "-o", str(folder / out),
                       "--catalog", str(tiny_catalog.root)])
        assert result.exit_code == 0, result.output
    return folder, len(objects)


def _run(arguments):
    return CliRunner().invoke(app, arguments)


def _score(folder, prediction, truth, catalog, *extra) -> dict:
    result = _run(["score", str(folder / prediction), str(folder / truth), "--catalog", str(catalog), "--json", *extra])
    assert result.exit_code == 0, result.output
    return json.loads(result.output)


def test_export_writes_one_scan_named_after_its_folder(room, tiny_catalog):
    folder, n = room
    (scan,) = json.loads((folder / "pred_s2c.json").read_text())
    assert scan["id_scan"] == folder.name and scan["n_aligned_models"] == n == len(scan["aligned_models"])
    first = scan["aligned_models"][0]
    spec_first = json.loads((folder / "scene_spec.json").read_text())["objects"][0]
    assert first["id_cad"] == spec_first["cad_id"]
    extents = np.asarray(tiny_catalog.get(spec_first["cad_id"]).extents)
    np.testing.assert_allclose(first["bbox"], extents[[0, 2, 1]] / 2)  # ShapeNet axes: y up


@pytest.mark.parametrize(("prediction", "truth"), [("pred_s2c.json", "scene_spec.json"),
                                                   ("recomposition.json", "gt_s2c.json"),
                                                   ("pred_s2c.json", "gt_s2c.json")])
def test_a_scan2cad_side_scores_as_the_file_it_was_exported_from(room, tiny_catalog, prediction, truth):
    folder, n = room
    ours = _score(folder, "recomposition.json", "scene_spec.json", tiny_catalog.root)
    theirs = _score(folder, prediction, truth, tiny_catalog.root)
    for name in ("CA", "PA", "PE", "TE", "RE", "SE", "GE", "n_gt", "n_pred"):
        assert theirs[name] == pytest.approx(ours[name], abs=1e-9), name
    assert ours["PA"] == pytest.approx((n - 1) / n)


def test_the_scan2cad_protocol_on_either_format(room, tiny_catalog):
    folder, n = room
    ours = _score(folder, "recomposition.json", "scene_spec.json", tiny_catalog.root, "--protocol", "scan2cad")
    assert ours["protocol"] == "scan2cad" and ours["instance_accuracy"] == pytest.approx((n - 1) / n)
    assert ours["alignments"][0]["pred_id"] is None  # the object moved 25 cm
    assert ours["class_accuracy"] <= 1.0 and sum(c["n_total"] for c in ours["per_class"].values()) == n
    theirs = _score(folder, "pred_s2c.json", "gt_s2c.json", tiny_catalog.root, "--protocol", "scan2cad")
    assert {k: theirs[k] for k in ("instance_accuracy", "class_accuracy", "per_class")} == \
        {k: ours[k] for k in ("instance_accuracy", "class_accuracy", "per_class")}


def test_two_scan2cad_files_score_without_a_catalog(room, tmp_path):
    folder, _ = room
    nowhere = tmp_path / "no_catalog"
    result = _run(["score", str(folder / "pred_s2c.json"), str(folder / "gt_s2c.json"), "--catalog", str(nowhere),
                   "--protocol", "scan2cad"])
    assert result.exit_code == 0, result.output
    assert result.output.startswith("class_accuracy ") and not nowhere.exists()


def test_export_refuses_what_scan2cad_cannot_hold(room, tiny_catalog, tmp_path):
    folder, _ = room
    spec = json.loads((folder / "scene_spec.json").read_text())
    spec["objects"][0].pop("cad_id")
    spec["objects"][0]["mesh"] = "chair.obj"
    (tmp_path / "mesh_spec.json").write_text(json.dumps(spec))
    result = _run(["export", str(tmp_path / "mesh_spec.json"), "--format", "scan2cad", "-o", str(tmp_path / "o.json"),
                   "--catalog", str(tiny_catalog.root)])
    assert result.exit_code == 2 and "objects[0]" in result.output and "cad_id" in result.output
    again = _run(["export", str(folder / "gt_s2c.json"), "--format", "scan2cad", "-o", str(tmp_path / "o.json"),
                  "--catalog", str(tiny_catalog.root)])
    assert again.exit_code == 2 and "already a Scan2CAD annotation" in again.output
    missing = _run(["export", str(folder / "recomposition.json"), "--format", "scan2cad", "-o",
                    str(tmp_path / "o.json"), "--catalog", str(tmp_path / "none")])
    assert missing.exit_code == 2 and "no CAD catalog" in missing.output
    assert not (tmp_path / "o.json").exists()
