"""A robot install: only ``jetson`` and ``protocol`` (and the robot's dependencies) importable.

The dispatcher must still give ``clmr run`` with its help, and refuse the simulator's commands in
one line instead of a traceback; no module of ``jetson``/``protocol`` may import ``sim``.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

from jetson.cli import ORDER
from tests.support.repo_paths import REPO

# Packages a robot install does not have: this checkout's simulator and the sim/cloud extras.
ABSENT = ("sim", "bench", "matplotlib", "scipy", "tqdm", "firebase_admin")

ROBOT_ONLY = f"""
import sys
from importlib.abc import MetaPathFinder

class Absent(MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {ABSENT!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None

sys.meta_path.insert(0, Absent())
from jetson.cli import main
sys.exit(main(sys.argv[1:]))
"""


def clmr_robot_only(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", ROBOT_ONLY, *argv], cwd=REPO, capture_output=True,
                          text=True, timeout=60)


def listed(stdout: str) -> dict[str, str]:
    """The top-level help's command table: name -> its line."""
    table = stdout.split("commands:\n", 1)[1]
    return {line.split()[0]: line for line in table.splitlines() if line.startswith("  ")}


def test_run_help_works_without_the_simulator():
    res = clmr_robot_only("run", "--help")
    assert res.returncode == 0, res.stderr
    assert "usage: clmr run" in res.stdout and "--port" in res.stdout
    assert "Traceback" not in res.stderr


def test_top_help_lists_run_and_marks_the_absent_commands():
    res = clmr_robot_only("--help")
    assert res.returncode == 0, res.stderr
    lines = listed(res.stdout)
    assert "serial port" in lines["run"]
    assert "not installed" in lines["sim"]


@pytest.mark.parametrize("command", ["sim", "sil", "device", "paper"])
def test_simulator_commands_are_refused_in_one_line(command):
    res = clmr_robot_only(command, "--help")
    assert res.returncode == 1
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"clmr {command}: not available") and "'sim'" in lines[0]


def test_full_install_gives_every_command():
    res = subprocess.run([sys.executable, "-m", "jetson.cli", "--help"], cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert list(listed(res.stdout))[:len(ORDER)] == list(ORDER)  # every command found, in the help's order
    assert "not installed" not in res.stdout


def _imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", ["jetson", "protocol"])
def test_robot_packages_never_import_the_simulator(package):
    offenders = sorted(str(p.relative_to(REPO)) for p in (REPO / package).rglob("*.py")
                       if _imported_packages(p) & {"sim", "bench", "tests"})
    assert offenders == []


SIM_MODULE = re.compile(r"(sim|bench|tests)(\.\w+)+")  # a dotted module name, not the command "sim"


def _module_names_in_strings(path: Path) -> list[str]:
    """String constants that are exactly a simulator module's dotted name (what importlib would load)."""
    tree = ast.parse(path.read_text(), str(path))
    strings = (node.value for node in ast.walk(tree)
               if isinstance(node, ast.Constant) and isinstance(node.value, str))
    return [text for text in strings if SIM_MODULE.fullmatch(text) and _is_module(text)]


def _is_module(dotted: str) -> bool:
    """A dotted name of this checkout's module or package (not a file name such as ``bench.md``)."""
    path = REPO.joinpath(*dotted.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def test_the_dispatcher_names_no_simulator_module():
    found = {str(p.relative_to(REPO)): names for p in (REPO / "jetson").rglob("*.py")
             if (names := _module_names_in_strings(p))}
    assert found == {}
