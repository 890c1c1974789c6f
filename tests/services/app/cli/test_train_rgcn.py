"""``recompose train rgcn`` end to end: scene-graph datasets in, weights, model card and a resumed run out."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from services.app.cli import app

torch = pytest.importorskip("torch")


@pytest.mark.slow
@pytest.mark.ci
def test_train_rgcn_writes_weights_and_a_model_card_and_resumes(tmp_path, tiny_catalog):
    from services.perception.rgcn.infer import load_rgcn

    runner = CliRunner()
    for split, n in (("train", 2), ("test", 1)):
        built = runner.invoke(app, ["dataset", "build", "scene", "--out", str(tmp_path / split), "--n", str(n),
                                    "--split", split, "--catalog", str(tiny_catalog.root), "--no-progress"])
        assert built.exit_code == 0, built.output
    weights = tmp_path / "weights" / "rgcn.pt"
    command = ["train", "rgcn", "--data", str(tmp_path / "train"), "--held-out", str(tmp_path / "test"),
               "--out", str(weights), "--checkpoints", str(tmp_path / "checkpoints"), "--nice", "0", "--no-progress"]
    first = runner.invoke(app, [*command, "--steps", "2"])
    assert first.exit_code == 0, first.output
    assert "held-out PA" in first.output and weights.is_file()
    resumed = runner.invoke(app, [*command, "--steps", "3", "--resume"])
    assert resumed.exit_code == 0, resumed.output
    network, record = load_rgcn(weights)
    assert record["steps"] == 3 and record["resumed"] and record["train_rooms"] == 2
    assert record["catalog_hash"] == tiny_catalog.hash and network.config.graph.feature_dim == 512
    card = (weights.parent / "RGCN_MODEL_CARD.md").read_text()
    assert "classical optimisation" in card and f"{record['parameters']:,} parameters" in card
