"""Suite-wide test setup: the support modules (test services) on sys.path, a tiny CAD catalog.

``tests/support`` holds small services and peer processes the transport and launcher tests
start; child processes (multiprocessing spawn, or the launcher via PYTHONPATH) find it too.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

SUPPORT = str(Path(__file__).resolve().parent / "support")
if SUPPORT not in sys.path:
    sys.path.insert(0, SUPPORT)


@pytest.fixture(scope="session")
def tiny_catalog(tmp_path_factory):
    """A CAD catalog with two variants of every category (one train, one test), built once per session."""
    from sim.catalog import build_catalog

    return build_catalog(tmp_path_factory.mktemp("catalog"), variants_per_category=2, progress=False)


@pytest.fixture
def router():
    """A Zenoh router inside the test process on a free loopback port (no scouting)."""
    from services.app.launcher import EmbeddedRouter

    router = EmbeddedRouter()
    yield router
    router.close()


@pytest.fixture
def client(router):
    """A client session connected to :func:`router`."""
    from common.config import TransportConfig
    from common.transport import open_session

    session = open_session(TransportConfig(connect=[router.endpoint]))
    yield session
    session.close()
