"""Weights files (common/weights_file.py): round trip, format and version checks, permissions, the
catalog check (a warning with both hashes, a refusal when strict)."""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import pytest

torch = pytest.importorskip("torch")

from common.weights_file import load_network, save_network  # noqa: E402


@dataclass
class LinearConfig:
    width: int = 3

    def to_json(self) -> dict:
        return asdict(self)


class Linear(torch.nn.Module):
    def __init__(self, config: LinearConfig):
        super().__init__()
        self.config = config
        self.layer = torch.nn.Linear(config.width, 1)


def build(config: dict) -> Linear:
    return Linear(LinearConfig(**config))


def test_a_saved_network_loads_back_in_eval_mode(tmp_path):
    torch.manual_seed(0)
    network = Linear(LinearConfig(width=4))
    path = tmp_path / "weights" / "linear.pt"
    save_network(path, "recompose-test", 2, network, {"steps": 5})
    loaded, metadata = load_network(path, "recompose-test", 2, build)
    assert metadata == {"steps": 5} and not loaded.training and loaded.config.width == 4
    torch.testing.assert_close(loaded.layer.weight, network.layer.weight)
    assert path.stat().st_mode & 0o777 == 0o644
    assert list(path.parent.iterdir()) == [path]


@pytest.mark.parametrize(("file_format", "version"), [("recompose-other", 2), ("recompose-test", 1)])
def test_another_format_or_version_is_refused(tmp_path, file_format, version):
    path = tmp_path / "linear.pt"
    save_network(path, "recompose-test", 2, Linear(LinearConfig()), {})
    with pytest.raises(ValueError, match="not"):
        load_network(path, file_format, version, build)


def test_check_catalog_warns_with_both_hashes_or_refuses_when_strict(caplog, tmp_path):
    from common.weights_file import CatalogMismatch, check_catalog

    logger = logging.getLogger("tests.weights_file")
    weights = tmp_path / "linear.pt"
    with caplog.at_level(logging.INFO, logger="tests.weights_file"):
        check_catalog(weights, "0aebb50b06bbd91f", "0aebb50b06bbd91f", strict=True, logger=logger)
        assert caplog.records == []
        check_catalog(weights, "0aebb50b06bbd91f", "7304e5542b533785", strict=False, logger=logger)
    (warning,) = caplog.records
    assert warning.levelno == logging.WARNING
    assert "0aebb50b06bbd91f" in warning.getMessage() and "7304e5542b533785" in warning.getMessage()
    assert warning.fields == {"weights": str(weights), "trained_on": "0aebb50b06bbd91f", "catalog": "7304e5542b533785"}
    with pytest.raises(CatalogMismatch, match="0aebb50b06bbd91f.*7304e5542b533785.*strict_catalog"):
        check_catalog(weights, "0aebb50b06bbd91f", "7304e5542b533785", strict=True, logger=logger)
    assert issubclass(CatalogMismatch, ValueError)


def test_check_catalog_without_a_catalog_only_refuses_when_strict(caplog, tmp_path):
    from common.weights_file import CatalogMismatch, check_catalog

    logger = logging.getLogger("tests.weights_file")
    with caplog.at_level(logging.INFO, logger="tests.weights_file"):
        check_catalog(tmp_path / "linear.pt", "0aebb50b06bbd91f", None, strict=False, logger=logger)
    assert [r.levelno for r in caplog.records] == [logging.INFO] and "no catalog" in caplog.records[0].getMessage()
    with pytest.raises(CatalogMismatch, match="no catalog"):
        check_catalog(tmp_path / "linear.pt", "0aebb50b06bbd91f", None, strict=True, logger=logger)
