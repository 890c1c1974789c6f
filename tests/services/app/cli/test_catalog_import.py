"""``recompose catalog import``: a folder of meshes becomes a catalog, with retrieval's caches and a word on categories."""

from __future__ import annotations

import json

from primitive_meshes import PRIMITIVES, write_primitives
from typer.testing import CliRunner

from common.catalog import Catalog
from services.app.cli import app


def _import(*arguments):
    return CliRunner().invoke(app, ["catalog", "import", *arguments, "--no-progress"])


def test_import_writes_a_catalog_list_shows_and_warns_of_untrained_categories(tmp_path):
    category_map = write_primitives(tmp_path)
    root = tmp_path / "catalog"
    result = _import(str(tmp_path / "meshes"), "--map", str(category_map), "--root", str(root))
    assert result.exit_code == 0, result.output
    assert f"5 models in 5 categories (crate, barrel, ball, cone, ring) imported at {root}" in result.stdout
    assert "warning: catalog categories crate, barrel, ball, cone, ring are not among the 14" in result.stderr
    assert "retrieval: model bank" in result.stdout
    listed = CliRunner().invoke(app, ["catalog", "list", "--root", str(root), "--json"])
    assert [m["id"] for m in json.loads(listed.stdout)["models"]] == list(PRIMITIVES)
    assert Catalog.load(root).origin == "imported"

    again = _import(str(tmp_path / "meshes"), "--map", str(category_map), "--root", str(root))
    assert again.exit_code == 2 and "--force" in again.output
    forced = _import(str(tmp_path / "meshes"), "--map", str(category_map), "--root", str(root), "--force")
    assert forced.exit_code == 0, forced.output
    build = CliRunner().invoke(app, ["catalog", "build", "--root", str(root), "--variants", "2"])
    assert build.exit_code == 2 and "imported catalog" in build.output and Catalog.load(root).origin == "imported"


def test_bad_arguments_and_maps_are_one_clear_error(tmp_path):
    category_map = write_primitives(tmp_path)
    root = str(tmp_path / "catalog")
    frame = _import(str(tmp_path / "meshes"), "--map", str(category_map), "--root", root, "--frame", "blender")
    assert frame.exit_code == 2 and "canonical, shapenet" in frame.output
    unit = _import(str(tmp_path / "meshes"), "--map", str(category_map), "--root", root, "--unit-m", "0")
    assert unit.exit_code == 2 and "must be positive" in unit.output
    (tmp_path / "bad.csv").write_text("model_id,category\nmissing_01,crate\n")
    bad = _import(str(tmp_path / "meshes"), "--map", str(tmp_path / "bad.csv"), "--root", root)
    assert bad.exit_code == 2 and "missing_01" in bad.output and "Traceback" not in bad.output
    assert not (tmp_path / "catalog").exists()
