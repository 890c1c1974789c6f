"""Fixtures for transport tests: an embedded router and client sessions on loopback."""

from __future__ import annotations

import pytest

from common.config import TransportConfig
from common.transport import open_session


@pytest.fixture
def session_factory(router):
    sessions = []

    def make():
        session = open_session(TransportConfig(connect=[router.endpoint]))
        sessions.append(session)
        return session

    yield make
    for session in sessions:
        session.close()
