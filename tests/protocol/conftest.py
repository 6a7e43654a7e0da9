"""Fixtures of the protocol tests."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from protocol_testlib import REPO, build_codec_tool

if str(REPO) not in sys.path:  # `tests.mpy_runner` importable under a bare `pytest` too
    sys.path.insert(0, str(REPO))


@pytest.fixture(scope="session")
def codec_tool(tmp_path_factory) -> Path:
    """The C++ test driver, built once per session with host g++ -Wall -Wextra -Werror."""
    return build_codec_tool(tmp_path_factory.mktemp("cpp") / "codec_tool")
