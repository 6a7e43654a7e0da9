"""The tree passes `ruff check` (rules in pyproject.toml), jetson/, protocol/ and sim/ pass `mypy`
(``[tool.mypy]`` in pyproject.toml), and every generated file is current: the protocol's
(`python -m protocol.gen`) and the configuration documents (`python -m sim.gen_config`)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.support.paths import REPO


def test_ruff_check_passes():
    run = subprocess.run([sys.executable, "-m", "ruff", "check", "."], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr


def test_mypy_passes():
    """The type check of the robot's packages and the simulator: no error (the packages and the
    third-party modules without type information are the config's)."""
    run = subprocess.run([sys.executable, "-m", "mypy"], cwd=REPO, capture_output=True, text=True,
                         timeout=240)
    assert run.returncode == 0, run.stdout + run.stderr


@pytest.mark.parametrize("generator", ["protocol.gen", "sim.gen_config"])
def test_generated_files_are_current(generator):
    run = subprocess.run([sys.executable, "-m", generator, "--check"], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
