"""robot.toml and the key tables are generated from the code's defaults: the template loads to exactly
those defaults, shows every key, and a default changed in the code makes the check fail."""

from __future__ import annotations

import dataclasses
import importlib.util
import inspect
import re
from pathlib import Path

import pytest

from jetson.config import load_toml, tomllib
from jetson.config_doc import BEGIN, END, key_table, leaves, splice, tables, toml_value
from jetson.motor import MotorsConfig, steer_actuator
from jetson.runtime.configuration import robot_template
from jetson.runtime.configuration.robot_config import load_robot_config, robot_config
from jetson.runtime.configuration.settings import DEFAULT_ROBOT_TOML, FULL_PACK_V, SupervisorConfig
from protocol import gen, gen_web
from protocol.database import DEFAULT_ROBOT_ID
from sim import gen_config
from tests.support.repo_paths import REPO

pytestmark = pytest.mark.unit


def _leaf_keys(obj, prefix: str = "", skip=()) -> set[str]:
    keys = {f"{prefix}{k.name}" for k in leaves(obj, skip)}
    for name, sub in tables(obj):
        keys |= _leaf_keys(sub, f"{prefix}{name}.")
    return keys


def _doc_keys(table: dict, prefix: str = "") -> set[str]:
    out = set()
    for k, v in table.items():
        out |= _doc_keys(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}"}
    return out


def test_the_template_loads_to_exactly_the_code_defaults():
    loaded, code = load_robot_config(), robot_config({})
    for f in dataclasses.fields(loaded):
        if f.name != "doc":
            assert getattr(loaded, f.name) == getattr(code, f.name), f.name


def test_the_template_shows_every_key_but_the_reference_source():
    doc = load_toml(DEFAULT_ROBOT_TOML)
    cfg = robot_config({})
    for name, obj in robot_template.sections(cfg).items():
        skip = robot_template.TRACKING_FROM_ROBOT if name == "tracking" else ()
        want = _leaf_keys(obj, skip=skip) - ({"source"} if name == "reference" else set())
        assert _doc_keys(doc[name]) == want, name
    assert _doc_keys(doc["controller"][cfg.controller]) == _leaf_keys(cfg.gains)
    text = DEFAULT_ROBOT_TOML.read_text()
    assert '# source = "trajectory"' in text and "'none'" in text        # unset, and "none" offered
    assert "battery_sense_wired = false" in text
    assert "[motors.steer]" in text and "[encoders.steer_sensor]" in text


def test_the_robots_edot_filter_is_one_definition_and_a_file_still_wins(tmp_path):
    assert robot_config({}).gains.limits.edot_filter_tau == 0.005
    assert robot_config({}, controller="smc").gains.limits.edot_filter_tau == 0.005
    over = {"controller": {"adaptive-nftsmc": {"limits": {"edot_filter_tau": 0.0, "edot_max": 5.0}}}}
    limits = robot_config(over).gains.limits
    assert limits.edot_filter_tau == 0.0 and limits.edot_max == 5.0


def test_a_default_changed_in_the_code_makes_the_check_fail(monkeypatch):
    assert gen.run(True, REPO, gen_config.targets()) == []
    cfg = robot_config({})
    faster = dataclasses.replace(cfg, runtime=dataclasses.replace(
        cfg.runtime, supervisor=dataclasses.replace(cfg.runtime.supervisor, max_speed=2.4)))
    monkeypatch.setattr(robot_template, "defaults", lambda: faster)
    stale = gen.run(True, REPO, gen_config.targets())
    assert set(stale) == {Path(robot_template.TEMPLATE), Path(robot_template.README)}
    assert gen_config.main(["--check"]) == 1


def test_a_changed_robot_id_makes_the_protocol_check_fail(monkeypatch):
    assert gen.run(True, REPO) == []
    monkeypatch.setattr(gen_web, "DEFAULT_ROBOT_ID", "clmr-02")
    assert set(gen.run(True, REPO)) == {gen.WEB_NAMES, gen.ESP32_CONFIG}


def _esp32_config():
    spec = importlib.util.spec_from_file_location("fwd_config_under_test", REPO / "esp32" / "fwd_config.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_robot_id_is_the_same_everywhere():
    from sim import rtdb, sil
    from sim.rtdb.forwarder_process import start_forwarder
    from web.telemetry.source import TelemetrySource

    page = re.search(r'export const DEFAULT_ROBOT_ID = "([^"]+)";',
                     (REPO / "web" / "js" / "protocol_flags.js").read_text()).group(1)
    esp32 = _esp32_config()
    found = {
        "page": page,
        "esp32": esp32.DEFAULT_ROBOT_ID,
        "esp32 default": esp32.check({"database_url": "http://127.0.0.1:9", "auth": {"token": "t"}})["robot"],
        "telemetry tools": TelemetrySource().robot,
        "sil": sil.ROBOT_ID,
        "rtdb": inspect.signature(rtdb.start).parameters["robots"].default[0],
        "forwarder": inspect.signature(start_forwarder).parameters["robot"].default,
    }
    assert set(found.values()) == {DEFAULT_ROBOT_ID}, found
    assert DEFAULT_ROBOT_ID == "clmr-01"  # the agreed layout: /robots/clmr-01 (ESP32 credentials, rules)
    assert 'from "./protocol_flags.js"' in (REPO / "web" / "js" / "settings.js").read_text()


def test_the_steering_rate_trip_is_above_the_steerings_fastest_slew():
    top = steer_actuator(MotorsConfig()).top_rate(FULL_PACK_V)
    limit = SupervisorConfig().max_steer_rate
    assert 20.0 < top < limit and limit >= 1.49 * top


def test_readme_tables_show_the_code_defaults():
    text = (REPO / robot_template.README).read_text()
    assert f"| `max_steer_rate` | {SupervisorConfig().max_steer_rate!r} |" in text
    assert "| `edot_filter_tau`" not in text  # the runtime's own sections only
    device = (REPO / gen_config.DEVICE_README).read_text()
    assert "| **`[device.faults]`** |" in device and "\\|duty\\|" in device


def test_toml_values_round_trip_and_tables_escape_pipes():
    for value in (0.0, 3e-05, 9.0 / 7.0, 1e9, -1, True, "a \"b\""):
        assert load_toml_text(f"x = {toml_value(value)}")["x"] == value
    with pytest.raises(ValueError):
        toml_value(float("inf"))
    rows = key_table(MotorsConfig(), "motors")
    assert all(row.count(" | ") == 3 for row in rows), rows


def test_splice_needs_its_markers():
    assert splice(f"a\n{BEGIN}\nold\n{END}\nb", "new", "x") == f"a\n{BEGIN}\nnew\n{END}\nb"
    with pytest.raises(ValueError, match="x: no generated region"):
        splice("no markers", "new", "x")


def load_toml_text(text: str) -> dict:
    return tomllib.loads(text)
