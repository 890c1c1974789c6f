"""``recompose train rgcn`` end to end: scene-graph datasets in; weights, model card, config and log in the run directory."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from services.app.cli import app

torch = pytest.importorskip("torch")


@pytest.mark.slow  # CI covers the shared run-directory code with the pose command's test
def test_train_rgcn_keeps_its_run_in_the_run_directory(tmp_path, tiny_catalog, check_run_directory):
    from services.perception.rgcn.infer import load_rgcn

    runner = CliRunner()
    for split, n in (("train", 2), ("test", 1)):
        built = runner.invoke(app, ["dataset", "build", "scene", "--out", str(tmp_path / split), "--n", str(n),
                                    "--split", split, "--catalog", str(tiny_catalog.root), "--no-progress"])
        assert built.exit_code == 0, built.output
    check_run_directory(["rgcn", "--data", str(tmp_path / "train"), "--held-out", str(tmp_path / "test")], "rgcn",
                        "rgcn.pt", "RGCN_MODEL_CARD.md")
    network, record = load_rgcn(tmp_path / "run" / "rgcn.pt")
    assert record["steps"] == 1 and not record["resumed"] and record["train_rooms"] == 2
    assert record["catalog_hash"] == tiny_catalog.hash and network.config.graph.feature_dim == 512
    card = (tmp_path / "run" / "RGCN_MODEL_CARD.md").read_text()
    assert "classical optimisation" in card and f"{record['parameters']:,} parameters" in card


def test_train_rgcn_without_held_out_rooms_says_how_to_build_them(tmp_path, cache):
    (tmp_path / "train").mkdir()
    (tmp_path / "train" / "manifest.json").write_text("{}")
    result = CliRunner().invoke(app, ["train", "rgcn", "--data", str(tmp_path / "train"), "--held-out",
                                      str(tmp_path / "absent"), "--run-dir", str(tmp_path / "run"), "--nice", "0"])
    assert result.exit_code != 0
    assert "recompose dataset build scene" in result.output and "--split test" in result.output
    assert not (tmp_path / "run").exists()
