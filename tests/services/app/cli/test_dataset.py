"""Tests of services/app/cli/dataset.py: ``recompose dataset build`` writes shards, resumes, refuses a mismatch."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from services.app.cli import app
from sim.datasets.shards import load_shard


def test_dataset_build_info_and_mismatch(tmp_path, tiny_catalog):
    out = tmp_path / "scene"
    command = ["dataset", "build", "scene", "--out", str(out), "--n", "1", "--split", "test", "--shard-size", "1",
               "--catalog", str(tiny_catalog.root), "--no-progress"]
    built = CliRunner().invoke(app, command)
    assert built.exit_code == 0, built.output
    assert "1 samples in 1 shards" in built.output
    shard = load_shard(out / "shard-00000.npz")
    assert len(shard["room_seed"]) == 1 and shard["object_offsets"][-1] == len(shard["gt_center"])
    written = (out / "shard-00000.npz").stat().st_mtime_ns
    again = CliRunner().invoke(app, command)
    assert again.exit_code == 0 and (out / "shard-00000.npz").stat().st_mtime_ns == written  # resumed: skipped
    info = CliRunner().invoke(app, ["dataset", "info", str(out), "--json"])
    assert json.loads(info.output)["complete"] is True
    other_seed = CliRunner().invoke(app, [*command, "--seed", "7"])
    assert other_seed.exit_code != 0 and "other parameters" in other_seed.output
    unknown = CliRunner().invoke(app, ["dataset", "build", "voxels", "--out", str(out), "--n", "1"])
    assert unknown.exit_code != 0
