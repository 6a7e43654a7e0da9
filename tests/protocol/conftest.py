"""Fixtures of the protocol tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from protocol_testlib import build_codec_tool


@pytest.fixture(scope="session")
def codec_tool(tmp_path_factory) -> Path:
    """The C++ test driver, built once per session with host g++ -Wall -Wextra -Werror."""
    return build_codec_tool(tmp_path_factory.mktemp("cpp") / "codec_tool")
