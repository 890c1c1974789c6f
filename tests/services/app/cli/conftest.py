"""Fixtures of the command-line tests: a cache of their own, a tiny pose dataset, and a check of
``recompose train`` run directories that also guards the package's shipped weights.

The training tests never install into the package: ``--install-dir`` points ``--install`` at a
temporary directory, and :func:`shipped_weights_untouched` fails a test that changes a shipped file
anyway.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner, Result

from services.app.cli import app

PACKAGE_WEIGHTS = [Path(__file__).resolve().parents[4] / "services" / part / "weights"
                   for part in ("perception", "retrieval")]


def _digests() -> dict[Path, str]:
    return {path: hashlib.sha256(path.read_bytes()).hexdigest()
            for directory in PACKAGE_WEIGHTS for path in sorted(directory.iterdir()) if path.is_file()}


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    """A cache root of the test's own (no configured catalog or dataset directory)."""
    monkeypatch.setenv("RECOMPOSE_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("RECOMPOSE_DATA", raising=False)
    monkeypatch.delenv("RECOMPOSE_CATALOG", raising=False)
    return tmp_path / "cache"


@pytest.fixture
def shipped_weights_untouched() -> Iterator[None]:
    """Fails the test if it changed, added or removed a file of the package's weights directories."""
    before = _digests()
    yield
    assert _digests() == before, "a test changed the package's shipped weights"


@pytest.fixture(scope="session")
def tiny_pose_dataset(tiny_catalog, tmp_path_factory) -> Path:
    """A pose dataset of 24 train-split scans of the tiny catalog, in two shards."""
    root = tmp_path_factory.mktemp("pose_dataset") / "pose_train"
    built = CliRunner().invoke(app, ["dataset", "build", "pose", "--out", str(root), "--n", "24", "--shard-size", "12",
                                     "--catalog", str(tiny_catalog.root), "--no-progress"])
    assert built.exit_code == 0, built.output
    return root


def _train(arguments: list[str]) -> Result:
    result = CliRunner().invoke(app, ["train", *arguments, "--nice", "0", "--threads", "1", "--no-progress"])
    assert result.exit_code == 0, result.output
    return result


def _steps_written(result: Result) -> int:
    """The step count of the summary line ``weights PATH: N steps, ...`` on stdout."""
    found = re.search(r"^weights .+: (\d+) steps", result.stdout, flags=re.MULTILINE)
    assert found, result.stdout
    return int(found.group(1))


@pytest.fixture
def check_run_directory(tmp_path, cache, shipped_weights_untouched) -> Callable[..., None]:
    """``check(arguments, network, weights, card)``: runs ``recompose train ARGUMENTS`` three times in
    one run directory — 2 steps, resumed to 3, then ``--fresh --install`` for 1 — and checks what
    each leaves in the run directory and in the install directory."""

    def check(arguments: list[str], network: str, weights: str, card: str) -> None:
        run_dir, install_dir = tmp_path / "run", tmp_path / "installed"
        command = [*arguments, "--run-dir", str(run_dir), "--install-dir", str(install_dir)]
        first = _train([*command, "--steps", "2"])
        assert _steps_written(first) == 2 and f"weights {run_dir / weights}" in first.stdout
        assert "from scratch" in first.stderr and "step 2/2 loss" in first.stderr  # progress on stderr
        for name in ("config.json", "train.log", "checkpoint.pt", weights, card):
            assert (run_dir / name).is_file(), name
        config = json.loads((run_dir / "config.json").read_text())
        assert config["network"] == network
        log = (run_dir / "train.log").read_text()
        assert "from scratch" in log and "step 2/2 loss" in log and "weights " in log
        assert not install_dir.exists()

        resumed = _train([*command, "--steps", "3"])
        assert _steps_written(resumed) == 3 and "resuming from checkpoint.pt" in resumed.stderr
        log = (run_dir / "train.log").read_text()
        assert "step 2/2 loss" in log and "resuming from checkpoint.pt" in log and "step 3/3 loss" in log
        assert not install_dir.exists()

        fresh = _train([*command, "--steps", "1", "--fresh", "--install"])
        assert _steps_written(fresh) == 1 and "started over" in fresh.stderr and "from scratch" in fresh.stderr
        log = (run_dir / "train.log").read_text()
        assert "step 1/1 loss" in log and "step 3/3" not in log and "resuming" not in log
        assert sorted(path.name for path in install_dir.iterdir()) == sorted([weights, card])
        for name in (weights, card):
            assert (install_dir / name).read_bytes() == (run_dir / name).read_bytes(), name
        assert f"installed {install_dir / weights}" in fresh.stdout

    return check
