"""The ``unit`` tier's guard (pyproject.toml registers the marker; README.md, *Tests*, names the loop).

A module joins the tier by its own ``pytestmark = pytest.mark.unit``, not by a list kept here: the
mark moves with the file when it is renamed or moved (a list here went stale with every layout
change), a new module stays out of the fast loop until its author says it belongs, and this guard
fails a marked test the day it starts a process, opens a pty or a socket, or sleeps
(tests/support/unit_tier.py; tests/test_lint.py checks the marked modules' imports and marks).
"""

from __future__ import annotations

import pytest

from tests.support.unit_tier import forbidden


@pytest.fixture(autouse=True)
def _unit_tier_guard(request):
    if request.node.get_closest_marker("unit") is None:
        yield
        return
    with forbidden():
        yield
