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
ESP32 = ROOT / "esp32"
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
    proc = _run(sys.executable, "-m", "protocol.gen", "--check")
    assert proc.returncode == 0, proc.stderr
    from protocol.flags import Faults, RunMode, Status, StopReason

    text = (WEB / "js" / "protocol_flags.js").read_text()
    for flag in (*Status, *Faults, *RunMode, *StopReason):
        assert f'"{int(flag)}": "{flag.name}"' in text


def _page_sample_keys() -> tuple[list[str], list[str]]:
    """NUMBER_KEYS and BOOL_KEYS as the page's own module exports them (run under node)."""
    assert NODE, "node is needed to read the page's modules"
    script = ('import { NUMBER_KEYS, BOOL_KEYS } from "./web/js/samples.js";'
              "console.log(JSON.stringify([NUMBER_KEYS, BOOL_KEYS]));")
    proc = _run(NODE, "--input-type=module", "-e", script)
    assert proc.returncode == 0, proc.stderr
    numbers, bools = json.loads(proc.stdout)
    return numbers, bools


def _forwarder_record() -> dict:
    """The record the ESP32 forwarder (esp32/telemetry_sample.py) makes of a complete sample."""
    if str(ESP32) not in sys.path:
        sys.path.insert(0, str(ESP32))
    import telemetry_sample as ts

    state = dict({name: 1 for name in ts.STATE_FIELDS}, type="TelemetryState", sample=7, t_ms=140)
    control = dict({name: 1 for name in ts.CONTROL_FIELDS}, type="TelemetryControl", sample=7)
    record, dropped = ts.record(ts.pack(state, control))
    assert dropped == 0
    return record


def test_the_page_reads_every_key_the_forwarder_writes_and_no_other():
    """samples.js NUMBER_KEYS / BOOL_KEYS against the forwarder's record of a complete sample, and
    the page tests' writer against both, so that the three layouts cannot drift apart; the duties
    (protocol v5) among them, as fractions of full scale."""
    from web_writer import circle_sample

    numbers, bools = _page_sample_keys()
    record = _forwarder_record()
    assert len(set(numbers)) == len(numbers) and not set(numbers) & set(bools)
    assert set(numbers) == {k for k, v in record.items() if not isinstance(v, bool)}
    assert set(bools) == {k for k, v in record.items() if isinstance(v, bool)}
    assert {"mode", "reason"} <= set(numbers)
    assert set(circle_sample(0, 0.0)) == set(record)
    assert {"duty_drive", "duty_steer"} <= set(numbers)
    assert (record["duty_drive"], record["duty_steer"]) == (0.01, 0.01)   # 1 % on the wire, a fraction stored
