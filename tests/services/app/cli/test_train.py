"""The ``recompose train`` commands speak one vocabulary (services/app/cli/train.py).

The shared options are listed here, not imported, so that renaming one in one command fails.
"""

from __future__ import annotations

import json
import re
from typing import Any

import pytest
import typer
from typer.testing import CliRunner

from services.app.cli import app

NETWORKS = ("pose", "rgcn", "retrieval")
SHARED = ("--data", "--held-out", "--run-dir", "--name", "--steps", "--seed", "--threads", "--nice", "--resume",
          "--fresh", "--progress", "--no-progress", "--install")
ALIKE = ("--run-dir", "--name", "--steps", "--seed", "--threads", "--nice", "--resume", "--progress", "--install",
         "--install-dir")
"""Options that mean the same in every command: the same help text and, but for the step and thread
counts, the same default."""
RETIRED = ("--val", "--test-data", "--work", "--checkpoints", "--out")


def _options(network: str) -> dict[str, Any]:
    """The command's click parameters by every name they go by (``--resume`` and ``--fresh`` alike)."""
    command = typer.main.get_command(app).commands["train"].commands[network]
    return {name: parameter for parameter in command.params for name in (*parameter.opts, *parameter.secondary_opts)}


@pytest.mark.parametrize("network", NETWORKS)
def test_help_lists_the_shared_options_and_none_retired(network):
    result = CliRunner().invoke(app, ["train", network, "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    listed = set(re.findall(r"--[a-z][a-z-]*", result.output))
    assert set(SHARED) <= listed, set(SHARED) - listed
    assert not listed & set(RETIRED)
    assert "--install-dir" not in listed  # the tests' install target, hidden


def test_the_three_commands_share_one_vocabulary():
    options = {network: _options(network) for network in NETWORKS}
    for name in ALIKE:
        helps = {network: options[network][name].help for network in NETWORKS}
        assert len(set(helps.values())) == 1, (name, helps)
    for name, default in (("--resume", True), ("--progress", True), ("--install", False), ("--name", "default"),
                          ("--nice", 10), ("--seed", 0), ("--run-dir", None)):
        assert {options[network][name].default for network in NETWORKS} == {default}, name
    for network in NETWORKS:
        assert not set(options[network]) & set(RETIRED), network


def test_a_checkpoint_of_another_run_is_a_usage_error_that_keeps_the_run_directory_config(tmp_path):
    from common.training_runs import CheckpointMismatch
    from services.app.cli.train import _training_run

    (tmp_path / "config.json").write_text('{"network": "pose"}')
    with (pytest.raises(typer.BadParameter, match="--fresh"),
          _training_run("pose_plain_chamfer", tmp_path, True, (), {"config": {}}, str, False)):
        raise CheckpointMismatch("checkpoint.pt holds a run of another network or loss; start over (--fresh)")
    assert json.loads((tmp_path / "config.json").read_text()) == {"network": "pose"}
    assert "stopped: BadParameter" in (tmp_path / "train.log").read_text()
