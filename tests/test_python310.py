"""The robot's code (jetson/, protocol/) runs on the Jetson's Python 3.10.

Every module under those packages is compiled and imported by a real 3.10 interpreter with only
the robot's base dependencies (numpy, pyserial, tomli). A module may fail to import only for want
of an optional extra (plots, cloud tools); any other failure fails the test.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess

import pytest

from tests.support.paths import REPO, repo_env

OPTIONAL = {"firebase_admin", "matplotlib", "scipy", "tqdm", "numba", "google"}

SCRIPT = r"""
import importlib, pkgutil, sys, pathlib
optional = set(sys.argv[1].split(","))
root = pathlib.Path(sys.argv[2])
bad = []
for pkg in ("jetson", "protocol"):
    for path in sorted((root / pkg).rglob("*.py")):
        try:
            compile(path.read_text(encoding="utf-8"), str(path), "exec")
        except SyntaxError as exc:
            bad.append(f"compile {path.relative_to(root)}: {exc}")
    for mod in pkgutil.walk_packages([str(root / pkg)], prefix=pkg + "."):
        try:
            importlib.import_module(mod.name)
        except ModuleNotFoundError as exc:
            if (exc.name or "").split(".")[0] not in optional:
                bad.append(f"import {mod.name}: {exc!r}")
        except Exception as exc:
            bad.append(f"import {mod.name}: {exc!r}")
print("\n".join(bad) if bad else "ok")
sys.exit(1 if bad else 0)
"""


def python310() -> str | None:
    """The 3.10 interpreter: $CLMR_PYTHON310, python3.10 on PATH, or a pyenv 3.10 install."""
    candidates = [os.environ.get("CLMR_PYTHON310")]
    candidates += sorted(glob.glob(os.path.expanduser("~/.pyenv/versions/3.10*/bin/python")))
    candidates.append(shutil.which("python3.10"))
    for c in candidates:
        if c and os.access(c, os.X_OK):
            probe = subprocess.run([c, "-c", "import sys; print(sys.version_info[:2])"],
                                   capture_output=True, text=True)
            if probe.returncode == 0 and "(3, 10)" in probe.stdout:
                return c
    return None


def test_robot_packages_import_on_python310():
    exe = python310()
    if exe is None:
        pytest.fail("no Python 3.10 interpreter found: .ci/setup installs one's base dependencies; "
                    "set CLMR_PYTHON310 to its path")
    env = repo_env(PYTHONDONTWRITEBYTECODE="1")
    run = subprocess.run([exe, "-c", SCRIPT, ",".join(sorted(OPTIONAL)), str(REPO)],
                         capture_output=True, text=True, env=env, cwd=REPO, timeout=240)
    assert run.returncode == 0, run.stdout + run.stderr
