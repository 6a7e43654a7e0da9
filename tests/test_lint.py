"""The tree passes `ruff check` (rules in pyproject.toml), jetson/, protocol/ and sim/ pass `mypy`
(``[tool.mypy]`` in pyproject.toml), and every generated file is current: the protocol's
(`python -m protocol.gen`) and the configuration documents (`python -m sim.gen_config`). No two
modules of the tree share a name (README.md, *Layout*). The modules of the ``unit`` tier import
nothing that leaves the process and carry no real-time mark (tests/conftest.py)."""

from __future__ import annotations

import ast
import subprocess
import sys
from collections import defaultdict

import pytest

from tests.support.repo_paths import REPO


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


# The folders whose Python modules must have names unique across all of them; __init__.py and
# conftest.py are one per package by design.
MODULE_FOLDERS = ("jetson", "protocol", "sim", "bench", "tests", "esp32", "web")
EXEMPT = {"__init__.py", "conftest.py"}


def modules_by_name(root) -> dict[str, list[str]]:
    """Every ``*.py`` module under :data:`MODULE_FOLDERS` of ``root``: file name -> its paths."""
    found: dict[str, list[str]] = defaultdict(list)
    for folder in MODULE_FOLDERS:
        for path in sorted((root / folder).rglob("*.py")):
            rel = path.relative_to(root)
            if path.name in EXEMPT or {"node_modules", "__pycache__"} & set(rel.parts):
                continue
            found[path.name].append(rel.as_posix())
    return found


def test_module_names_are_unique(tmp_path):
    # the check itself finds a duplicate in a tree made to have one
    for rel in ("sim/a/summary.py", "jetson/summary.py", "web/node_modules/x/summary.py", "tests/conftest.py",
                "bench/conftest.py"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).touch()
    assert {n: p for n, p in modules_by_name(tmp_path).items() if len(p) > 1} == {
        "summary.py": ["jetson/summary.py", "sim/a/summary.py"]}

    found = modules_by_name(REPO)
    assert len(found) > 100  # the tree was walked
    assert {name: paths for name, paths in found.items() if len(paths) > 1} == {}


# What a `unit` module (tests/conftest.py) may not import: process starters, ports, pty hosts, a browser.
# tests/support/unit_tier.py fails the calls themselves at run time; this finds them before a run.
OUT_OF_PROCESS = ("subprocess", "multiprocessing", "serial", "selenium", "tests.support.pty", "device_host",
                  "firmware_link", "ros_master", "web_browser")
REAL_TIME_MARKS = ("sil", "pil", "browser")


def marks_and_imports(source: str) -> tuple[set[str], set[str]]:
    """The ``pytest.mark.*`` names in a module's ``pytestmark`` and the modules it imports."""
    marks: set[str] = set()
    imports: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "pytestmark" for t in node.targets):
            marks |= {a.attr for a in ast.walk(node.value)
                      if isinstance(a, ast.Attribute) and getattr(a.value, "attr", "") == "mark"}
        elif isinstance(node, ast.Import):
            imports |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imports.add(node.module)
    return marks, imports


def leaves_the_process(imports: set[str]) -> set[str]:
    return {m for m in imports if any(m == o or m.startswith(o + ".") for o in OUT_OF_PROCESS)}


def test_unit_modules_stay_in_process():
    marks, imports = marks_and_imports("import subprocess\nfrom tests.support.pty import Pty\n"
                                       "pytestmark = [pytest.mark.unit, pytest.mark.sil]\n")
    assert marks == {"unit", "sil"} and leaves_the_process(imports) == {"subprocess", "tests.support.pty"}

    unit, wrong = [], {}
    for path in sorted((REPO / "tests").rglob("test_*.py")):
        marks, imports = marks_and_imports(path.read_text(encoding="utf-8"))
        if "unit" not in marks:
            continue
        unit.append(path)
        bad = leaves_the_process(imports) | (marks & set(REAL_TIME_MARKS))
        if bad:
            wrong[path.relative_to(REPO).as_posix()] = sorted(bad)
    assert len(unit) >= 20  # the tier was found
    assert wrong == {}
