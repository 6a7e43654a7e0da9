"""The robot's code (jetson/, protocol/) runs on the Jetson's Python: 3.8 (JetPack 5) and 3.10 (JetPack 6).

For each of those versions a real interpreter, with only the robot's base dependencies (numpy,
pyserial, tomli; pytest for the unit tests), compiles and imports every module under those
packages, runs the runtime's tests that need no sim/ and finds a ``clmr`` command registered as
an entry point. A module may fail to import only for want of an optional extra (plots, cloud
tools); any other failure fails the test. A machine without the interpreter or its dependencies
fails (``.ci/setup`` installs them), never skips.
"""

from __future__ import annotations

import glob
import os
import re
import shutil
import subprocess

import pytest

from tests.support.repo_paths import REPO, repo_env

OPTIONAL = {"firebase_admin", "matplotlib", "scipy", "tqdm", "numba", "google"}
VERSIONS = [(3, 8), (3, 10)]
BASE = ("numpy", "serial", "tomli", "pytest", "pytest_timeout")
# The runtime's tests that need nothing of sim/: its units, the link, bad input, the estimator, the logs.
UNIT_TESTS = tuple(f"tests/runtime/test_{name}.py" for name in ("units", "link", "bad_input",
                                                                "estimator_spikes", "nav",
                                                                "mcap_log", "log_process",
                                                                "estimator_reconnect",
                                                                "gain_bound", "udp_flood",
                                                                "udp_client", "run_folder", "cli_bounds"))
# The whole cycle against the firmware's model (sim.device.firmware_model: the one definition of the
# Mega's behaviour), which imports sim/ (Python 3.10+): on JetPack 6's Python only.
MODEL_TESTS = tuple(f"tests/runtime/test_{name}.py" for name in ("arming", "nav_requests", "udp_replies",
                                                                 "stops"))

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


def interpreter(version: tuple[int, int]) -> str | None:
    """A ``version`` interpreter: $CLMR_PYTHON38 / $CLMR_PYTHON310, a pyenv install, or python3.X on PATH."""
    tag = f"{version[0]}.{version[1]}"
    candidates = [os.environ.get(f"CLMR_PYTHON{version[0]}{version[1]}")]
    candidates += sorted(glob.glob(os.path.expanduser(f"~/.pyenv/versions/{tag}.*/bin/python")))
    candidates.append(shutil.which(f"python{tag}"))
    for c in candidates:
        if c and os.access(c, os.X_OK):
            probe = subprocess.run([c, "-c", "import sys; print(tuple(sys.version_info[:2]))"],
                                   capture_output=True, text=True)
            if probe.returncode == 0 and probe.stdout.strip() == str(version):
                return c
    return None


@pytest.fixture(params=VERSIONS, ids=lambda v: f"py{v[0]}{v[1]}")
def robot_python(request) -> tuple[tuple[int, int], str]:
    """(version, path) of an interpreter that has the robot's base dependencies; fails otherwise."""
    version = request.param
    exe = interpreter(version)
    tag = f"{version[0]}{version[1]}"
    if exe is None:
        pytest.fail(f"no Python {version[0]}.{version[1]} interpreter found: .ci/setup installs one's "
                    f"base dependencies; set CLMR_PYTHON{tag} to its path")
    probe = subprocess.run([exe, "-c", f"import {', '.join(BASE)}"], capture_output=True, text=True)
    assert probe.returncode == 0, f"{exe} lacks the robot's base dependencies (run .ci/setup): {probe.stderr}"
    return version, exe


def test_robot_packages_import(robot_python):
    _, exe = robot_python
    env = repo_env(PYTHONDONTWRITEBYTECODE="1")
    run = subprocess.run([exe, "-c", SCRIPT, ",".join(sorted(OPTIONAL)), str(REPO)],
                         capture_output=True, text=True, env=env, cwd=REPO, timeout=240)
    assert run.returncode == 0, run.stdout + run.stderr


def test_runtime_unit_tests_pass(robot_python):
    version, exe = robot_python
    env = repo_env(PYTHONDONTWRITEBYTECODE="1")
    # the runtime's unit tests; a file's `sil` test needs sim/ (Python 3.10+ and the workstation's extras)
    tests = UNIT_TESTS + (MODEL_TESTS if version >= (3, 10) else ())
    run = subprocess.run([exe, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "not sil", *tests],
                         capture_output=True, text=True, env=env, cwd=REPO, timeout=240)
    tail = run.stdout[-3000:] + run.stderr[-2000:]
    assert run.returncode == 0, tail
    passed = re.search(r"(\d+) passed", run.stdout)
    assert passed and int(passed.group(1)) >= 60, f"too few unit tests ran:\n{tail}"
    assert not re.search(r"\d+ (failed|error)", run.stdout), tail


def test_dispatcher_finds_registered_commands(robot_python, tmp_path):
    """``clmr`` finds commands through entry points (3.8/3.9 have no ``entry_points(group=)``)."""
    _, exe = robot_python
    dist = tmp_path / "clmr_probe-0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: clmr-probe\nVersion: 0\n")
    (dist / "entry_points.txt").write_text("[clmr.commands]\nprobe = clmr_probe_registry:probe\n")
    (tmp_path / "clmr_probe_registry.py").write_text(
        "from jetson.cli import Command\nprobe = Command('clmr_probe_registry', 'a registered probe')\n")
    env = repo_env(PYTHONDONTWRITEBYTECODE="1")
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env["PYTHONPATH"]])
    run = subprocess.run([exe, "-c", "from jetson.cli import commands; print(sorted(commands()))"],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    assert run.returncode == 0, run.stderr
    assert "'probe'" in run.stdout and "'run'" in run.stdout, run.stdout
