"""The forwarder's default backlog and batch fit the ESP32's heap (esp32/README.md, "Memory"), as
measured on the MicroPython interpreter with ``gc.mem_alloc()``."""

from __future__ import annotations

import json
import re

import pytest
from telemetry_frames import FORWARDER_DIR, frames

from tests.mpy_runner import run_micropython

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(120)]

MODULES = ["clmr_protocol", "db_layout", "telemetry_sample", "backlog", "forwarder", "fwd_config"]
README = (FORWARDER_DIR / "README.md").read_text(encoding="utf-8")


def _figure(label: str) -> float:
    """A number from the README's budget table: ``| label | 123 ... |``."""
    match = re.search(r"^\| " + re.escape(label) + r" \| ([\d.]+)", README, re.MULTILINE)
    assert match, f"esp32/README.md has no budget line {label!r}"
    return float(match.group(1))


def _measure(batch_max: int) -> dict:
    modules = {name: FORWARDER_DIR / f"{name}.py" for name in MODULES}
    here = FORWARDER_DIR.parent / "tests" / "telemetry"
    modules["forwarder_scenario"] = here / "forwarder_scenario.py"
    modules["forwarder_memory"] = here / "forwarder_memory.py"
    stream = b"".join(frames(i) for i in range(batch_max + 5))
    script = ("import json, forwarder_memory as m\n"
              "stream = open('/data/s.bin', 'rb').read()\n"
              f"print(json.dumps(m.measure(stream, {len(frames(0))}, {batch_max})))\n")
    return json.loads(run_micropython(script, modules=modules, files={"/data/s.bin": stream}))


@pytest.fixture(scope="module")
def defaults() -> dict:
    import fwd_config

    batch_max, capacity = fwd_config.NUMBERS["batch_max"][0], fwd_config.NUMBERS["capacity"][0]
    return {"batch_max": batch_max, "capacity": capacity, "measured": _measure(batch_max)}


def test_the_readme_states_the_measured_figures(defaults):
    got = defaults["measured"]
    assert got["sent"] and got["samples"] == defaults["batch_max"]          # a whole batch went out
    assert _figure("backlog entry (bytes per sample)") == pytest.approx(got["entry"], rel=0.05)
    assert _figure(f"one send of a full batch ({defaults['batch_max']} samples), kB") == pytest.approx(
        got["allocated"] / 1000, rel=0.05)
    assert _figure("default capacity (samples)") == defaults["capacity"]
    assert _figure("default batch_max (samples)") == defaults["batch_max"]


def test_the_default_backlog_and_batch_fit_the_budget(defaults):
    budget = (_figure("free heap with Wi-Fi up, kB") - _figure("TLS session, kB")
              - _figure("margin (decoder, Wi-Fi, fragmentation), kB")) * 1000
    got = defaults["measured"]
    need = defaults["capacity"] * got["entry"] + got["allocated"]
    assert need <= budget, (need, budget)
    old = _measure(25)                                                      # the former defaults
    assert 400 * old["entry"] + old["allocated"] > budget                  # 400 samples, batches of 25
