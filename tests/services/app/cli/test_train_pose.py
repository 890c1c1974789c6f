"""Tests of ``recompose train pose`` (services/app/cli/train.py): it names the dataset it needs."""

from __future__ import annotations

from typer.testing import CliRunner

from services.app.cli import app


def test_train_pose_without_a_dataset_says_how_to_build_one(tmp_path):
    result = CliRunner().invoke(app, ["train", "pose", "--data", str(tmp_path / "absent"), "--out",
                                      str(tmp_path / "pose.pt"), "--work", str(tmp_path / "work"), "--nice", "0"])
    assert result.exit_code != 0
    assert "recompose dataset build pose" in result.output
    assert not (tmp_path / "pose.pt").exists()
