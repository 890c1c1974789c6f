"""A training run's directory (common/training_runs.py): config, starting over, atomic installs."""

from __future__ import annotations

import json
import stat

import pytest

from common.training_runs import CONFIG_FILE, discard_run, install, write_atomically, write_config


def test_config_is_json_with_paths_as_strings(tmp_path):
    path = write_config(tmp_path / "run", {"network": "rgcn", "data": tmp_path / "scene_train", "steps": 3})
    assert path == tmp_path / "run" / CONFIG_FILE
    assert json.loads(path.read_text()) == {"network": "rgcn", "data": str(tmp_path / "scene_train"), "steps": 3}


def test_starting_over_removes_only_what_a_run_writes(tmp_path):
    for name in ("config.json", "train.log", "checkpoint.pt", "rgcn.pt", "notes.txt"):
        (tmp_path / name).write_text(name)
    removed = discard_run(tmp_path, ("rgcn.pt", "RGCN_MODEL_CARD.md"))
    assert sorted(path.name for path in removed) == ["checkpoint.pt", "config.json", "rgcn.pt", "train.log"]
    assert [path.name for path in tmp_path.iterdir()] == ["notes.txt"]


def test_install_replaces_files_whole_and_readable(tmp_path):
    run, package = tmp_path / "run", tmp_path / "package"
    run.mkdir()
    package.mkdir()
    (run / "rgcn.pt").write_bytes(b"new weights")
    (run / "RGCN_MODEL_CARD.md").write_text("new card")
    (package / "rgcn.pt").write_bytes(b"old weights")
    installed = install([run / "rgcn.pt", run / "RGCN_MODEL_CARD.md"], package)
    assert installed == [package / "rgcn.pt", package / "RGCN_MODEL_CARD.md"]
    assert (package / "rgcn.pt").read_bytes() == b"new weights" and (package / "RGCN_MODEL_CARD.md").read_text() == "new card"
    assert stat.S_IMODE((package / "rgcn.pt").stat().st_mode) == 0o644
    assert sorted(path.name for path in package.iterdir()) == ["RGCN_MODEL_CARD.md", "rgcn.pt"]  # no partial left


def test_a_failed_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "pose.pt"
    target.write_bytes(b"shipped")

    def fail(path):
        path.write_bytes(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomically(target, fail)
    assert target.read_bytes() == b"shipped" and [path.name for path in tmp_path.iterdir()] == ["pose.pt"]
