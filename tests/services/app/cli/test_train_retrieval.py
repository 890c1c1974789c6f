"""``recompose train retrieval`` end to end: a pose dataset in; weights, model card, config and log in the run directory."""

from __future__ import annotations

import json

import pytest


@pytest.mark.slow
@pytest.mark.ci
def test_train_retrieval_keeps_its_run_in_the_run_directory(tmp_path, tiny_catalog, tiny_pose_dataset,
                                                            check_run_directory):
    check_run_directory(["retrieval", "--data", str(tiny_pose_dataset), "--catalog", str(tiny_catalog.root)],
                        "retrieval", "retrieval.pt", "MODEL_CARD.md")
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["catalog_hash"] == tiny_catalog.hash and config["config"]["steps"] == 1
    assert config["data"] == [str(tiny_pose_dataset)] and config["held_out"] == []
    assert tiny_catalog.hash in (tmp_path / "run" / "MODEL_CARD.md").read_text()
