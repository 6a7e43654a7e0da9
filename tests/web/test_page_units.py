"""The page's pure JavaScript modules under node's test runner, and the generated/vendored files."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.browser, pytest.mark.timeout(60)]

ROOT = Path(__file__).resolve().parents[2]
WEB = ROOT / "web"
NODE = shutil.which("node")


def _run(*cmd: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=50)


def test_js_units():
    assert NODE, "node is needed for the page's unit tests"
    proc = _run(NODE, "--test", str(Path(__file__).with_name("js")))
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "# fail 0" in proc.stdout and "# pass 0" not in proc.stdout


def test_vendored_chart_library_matches_the_lock_file():
    assert (WEB / "node_modules" / "chart.js").is_dir(), "run `npm ci` in web/ (as .ci/setup does)"
    proc = _run("npm", "run", "--silent", "vendor:check", cwd=WEB)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    locked = json.loads((WEB / "package-lock.json").read_text())["packages"]["node_modules/chart.js"]
    vendored = (WEB / "vendor" / "chart.umd.min.js").read_text()[:200]
    assert f"Chart.js v{locked['version']}" in vendored
    assert locked["license"] == "MIT" and (WEB / "vendor" / "chart.js.LICENSE.md").is_file()


def test_flag_names_are_generated_from_the_protocol_table():
    proc = _run(sys.executable, str(WEB / "tools" / "export_flags.py"), "--check")
    assert proc.returncode == 0, proc.stderr
    from protocol.flags import Faults, Status

    text = (WEB / "js" / "protocol_flags.js").read_text()
    for flag in (*Status, *Faults):
        assert f'"{int(flag)}": "{flag.name}"' in text
