"""Fixtures of the runtime tests: the Mega's side of a pty, scripted by the test."""

from __future__ import annotations

import pytest

from tests.support.pty import ProtocolPeer


@pytest.fixture
def peer(tmp_path):
    """A protocol peer whose port path is a symlink in tmp_path (closed after the test)."""
    p = ProtocolPeer(tmp_path)
    yield p
    p.close()
