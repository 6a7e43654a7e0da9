"""A built wheel works, not only an editable install.

The wheel is built from a copy of the checkout's sources, installed with its dependencies into a
fresh virtual environment (no access to the checkout's editable install: ``jetson.__file__`` is
checked to be the venv's), and ``clmr sil`` and ``clmr rtdb`` run there from a temporary working
directory: the firmware headers and the database rules they read must be in the wheel.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

from tests.support.repo_paths import REPO

# What the build reads: the package sources, the metadata and the data files setup.py ships.
SOURCES = ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "jetson", "sim", "protocol", "web",
           "arduino/clmr_firmware/src", "esp32/database.rules.json")
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build", "node_modules", "runs")
PIP = ("-m", "pip", "--disable-pip-version-check")
ADDRESS = re.compile(r"Realtime Database on http://127\.0\.0\.1:(\d+)")


def _copy_sources(dest: Path) -> Path:
    for rel in SOURCES:
        src, dst = REPO / rel, dest / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dst, ignore=IGNORE)
        else:
            shutil.copy2(src, dst)
    return dest


def _clean_env(**extra: str) -> dict[str, str]:
    """The environment without anything that would put the checkout on the venv's path."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    return dict(env, PYTHONDONTWRITEBYTECODE="1", **extra)


def _run(cmd: list, cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, env=_clean_env(), cwd=cwd,
                          timeout=timeout)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The bin/ folder of a fresh venv with the built wheel (and its dependencies) installed."""
    work = tmp_path_factory.mktemp("wheel")
    src = _copy_sources(work / "src")
    dist = work / "dist"
    build = _run([sys.executable, *PIP, "wheel", "-q", "--no-deps", "-w", dist, src], work, 180)
    assert build.returncode == 0, build.stdout + build.stderr
    (wheel,) = dist.glob("clmr-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "sim/rtdb/database.rules.json" in names and "sim/device/firmware_src/fw_config.h" in names, names
    # the monitoring tools' Python (web/), not the page's npm tree or its lock files
    assert "web/run_plots.py" in names and "web/telemetry/reader.py" in names, names
    assert not [n for n in names if "node_modules" in n or n.startswith("web/package")], names
    env_dir = work / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    bin_dir = env_dir / "bin"
    install = _run([bin_dir / "python", *PIP, "install", "-q", wheel], work, 300)
    assert install.returncode == 0, install.stdout + install.stderr
    return bin_dir


def test_wheel_not_the_checkout(installed, tmp_path):
    where = "import jetson, sim, protocol; print(jetson.__file__, sim.__file__, protocol.__file__)"
    probe = _run([installed / "python", "-c", where], tmp_path, 60)
    assert probe.returncode == 0, probe.stderr
    venv_dir = installed.parent.resolve()
    for path in probe.stdout.split():
        assert Path(path).resolve().is_relative_to(venv_dir), f"{path}: not the wheel's (checkout on path?)"


def test_wheel_runs_sil(installed, tmp_path):
    run = _run([installed / "clmr", "sil", "--duration", "2", "--no-telemetry"], tmp_path, 120)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    folder = re.search(r"run folder: (\S+)", run.stdout)
    assert folder, run.stdout[-2000:]
    for name in ("summary.json", "cycles.csv", "run.mcap"):  # the robot's run folder, mcap a base dependency
        assert (tmp_path / folder.group(1) / name).is_file(), (name, run.stdout[-2000:])


def test_wheel_runs_rtdb(installed, tmp_path):
    proc = subprocess.Popen([str(installed / "clmr"), "rtdb", "--port", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=_clean_env(PYTHONUNBUFFERED="1"),
                            cwd=tmp_path)
    try:
        first = proc.stdout.readline() + proc.stdout.readline()  # its address, then its rules file
        found = ADDRESS.search(first)
        assert found, first + (proc.stdout.read() if proc.poll() is not None else "")
        with socket.create_connection(("127.0.0.1", int(found.group(1))), timeout=5) as conn:
            conn.sendall(b"GET /.json?ns=clmr HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n")
            assert conn.recv(64).startswith(b"HTTP/1."), "the database did not answer HTTP"
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, first + rest
    assert "sim/rtdb/database.rules.json" in first + rest, first + rest
