"""``recompose segmentation export``: a model file the model preset serves, and clear errors."""

from __future__ import annotations

import re

import numpy as np
from typer.testing import CliRunner

from services.app.cli import app
from services.segmentation.exported import load_heads

runner = CliRunner()


def plain(output: str) -> str:
    """The output without rich's error box and line wrapping."""
    return re.sub(r"[\s│╭╮╰╯─]+", " ", output)


def test_export_writes_a_torchscript_model_the_model_preset_loads(random_weights, tmp_path):
    out = tmp_path / "ours.ts"
    result = runner.invoke(app, ["segmentation", "export", "--format", "torchscript", "--out", str(out),
                                 "--weights", str(random_weights)])
    assert result.exit_code == 0, result.output
    assert "model_input_size: [80, 60]" in result.output
    semantic, centre, offsets = load_heads(out)(np.zeros((2, 4, 60, 80), np.float32))
    assert semantic.shape == (2, 15, 60, 80) and offsets.shape == (2, 2, 60, 80)


def test_export_names_missing_weights_and_a_wrong_suffix(random_weights, tmp_path):
    result = runner.invoke(app, ["segmentation", "export", "--format", "onnx", "--out", str(tmp_path / "m.onnx"),
                                 "--weights", str(tmp_path / "absent.pt")])
    assert result.exit_code == 2 and "absent.pt does not exist" in plain(result.output)
    result = runner.invoke(app, ["segmentation", "export", "--format", "onnx", "--out", str(tmp_path / "m.pt"),
                                 "--weights", str(random_weights)])
    assert result.exit_code == 2 and "ends in .onnx" in plain(result.output)
