"""tests/mpy_runner.py: runs scripts on MicroPython with modules and files, and fails loudly."""

from __future__ import annotations

import pytest

from tests import mpy_runner
from tests.mpy_runner import MicroPythonError, MicroPythonUnavailable, run_micropython

pytestmark = pytest.mark.timeout(120)


def test_runs_on_micropython_with_modules_and_files():
    out = run_micropython(
        "import sys, pkg.helper as h\n"
        "print(sys.implementation.name, h.twice(21), open('/d/x.bin', 'rb').read())",
        modules={"pkg.helper": "def twice(x):\n    return 2 * x\n", "pkg.__init__": ""},
        files={"/d/x.bin": b"\x00\xff"})
    assert out.split() == ["micropython", "42", "b'\\x00\\xff'"]


def test_a_raising_script_reports_its_traceback():
    with pytest.raises(MicroPythonError, match="ZeroDivisionError"):
        run_micropython("x = 1\nprint(x / 0)")


def test_missing_package_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setattr(mpy_runner, "ENTRY", tmp_path / "missing.mjs")
    with pytest.raises(MicroPythonUnavailable, match="npm ci"):
        run_micropython("print(1)")


def test_missing_node_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(mpy_runner.shutil, "which", lambda name: None)
    with pytest.raises(MicroPythonUnavailable, match="node"):
        run_micropython("print(1)")
