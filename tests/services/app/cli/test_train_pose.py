"""``recompose train pose`` (services/app/cli/train.py): it names the dataset it needs, and keeps a run in its run directory."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from services.app.cli import app


def test_train_pose_without_a_dataset_says_how_to_build_one(tmp_path, cache):
    result = CliRunner().invoke(app, ["train", "pose", "--data", str(tmp_path / "absent"), "--run-dir",
                                      str(tmp_path / "run"), "--nice", "0"])
    assert result.exit_code != 0
    assert "recompose dataset build pose" in result.output
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
@pytest.mark.ci
def test_train_pose_keeps_its_run_in_the_run_directory(tiny_pose_dataset, check_run_directory):
    check_run_directory(["pose", "--data", str(tiny_pose_dataset)], "pose", "pose.pt", "MODEL_CARD.md")
