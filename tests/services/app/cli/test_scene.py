"""Tests of services/app/cli/scene.py: ``recompose scene generate`` writes the seeded room and a preview."""

from __future__ import annotations

from typer.testing import CliRunner

from common.scene_spec import SceneSpec
from services.app.cli import app
from sim.rooms import generate_room


def test_scene_generate_writes_spec_and_preview(tmp_path, tiny_catalog):
    out, preview = tmp_path / "room.json", tmp_path / "room.png"
    result = CliRunner().invoke(app, ["scene", "generate", "--seed", "3", "--out", str(out), "--preview",
                                      str(preview), "--catalog", str(tiny_catalog.root)])
    assert result.exit_code == 0, result.output
    assert SceneSpec.load(out).to_dict() == generate_room(3, tiny_catalog).to_dict()
    assert preview.read_bytes()[:4] == b"\x89PNG"


def test_scene_generate_train_split_and_bad_split(tmp_path, tiny_catalog):
    out = tmp_path / "train.json"
    ok = CliRunner().invoke(app, ["scene", "generate", "--seed", "1", "--out", str(out), "--split", "train",
                                  "--catalog", str(tiny_catalog.root)])
    assert ok.exit_code == 0, ok.output
    assert {tiny_catalog.get(o.cad_id).split for o in SceneSpec.load(out).objects} == {"train"}
    bad = CliRunner().invoke(app, ["scene", "generate", "--seed", "1", "--out", str(out), "--split", "val",
                                   "--catalog", str(tiny_catalog.root)])
    assert bad.exit_code != 0
