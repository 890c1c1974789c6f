"""The chaos suite's shared fixtures: the undisturbed scans of the room, measured once per
session, and the fault table the cases fill (tests/chaos/chaos_harness.py)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the cases import chaos_harness

from chaos_harness import BASELINES, Baselines, FaultTable, assert_scan_completed, run_scan  # noqa: E402


@pytest.fixture(scope="session")
def baselines(tiny_catalog, tmp_path_factory) -> Baselines:
    """Three undisturbed scans of the room, each completed normally."""
    root = tmp_path_factory.mktemp("undisturbed")
    scans = [run_scan(tiny_catalog, root / f"run{i}") for i in range(BASELINES)]
    for scan in scans:
        assert_scan_completed(scan)
    return Baselines(scans)


@pytest.fixture(scope="session")
def fault_table(tmp_path_factory) -> FaultTable:
    """Where the cases write their rows: ``$CHAOS_TABLE`` or the session's temporary directory."""
    path = Path(os.environ.get("CHAOS_TABLE") or tmp_path_factory.getbasetemp() / "chaos_faults.json")
    return FaultTable(path)
