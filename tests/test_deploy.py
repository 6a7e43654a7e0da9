"""The Jetson's deployment files (jetson/deploy/): the systemd unit and the udev rules.

The unit is checked by ``systemd-analyze verify`` (any warning about it fails) and its
``ExecStart`` is parsed by the real ``clmr run`` argument parser; the udev rules are parsed here
(every rule: SUBSYSTEM, ATTRS{idVendor}, ATTRS{idProduct}, SYMLINK) and must name every board of
the table below, each USB id under exactly one name.
"""

from __future__ import annotations

import argparse
import configparser
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from jetson.runtime import run_command
from tests.support.repo_paths import REPO

DEPLOY = REPO / "jetson" / "deploy"
UNIT, RULES = DEPLOY / "clmr.service", DEPLOY / "99-clmr.rules"
# USB vendor:product ids of the boards and the stable name each must get.
BOARDS = {("2341", "0042"): "clmr-mega",   # Arduino Mega 2560 (ATmega16U2)
          ("1a86", "7523"): "clmr-mega",   # Mega 2560 clones, CH340
          ("10c4", "ea60"): "clmr-esp32",  # ESP32, CP210x
          ("1a86", "55d4"): "clmr-esp32"}  # ESP32, CH9102
RULE_KEY = re.compile(r'\s*([A-Z_]+(?:\{[^}]+\})?)\s*(==|!=|\+=|-=|:=|=)\s*"([^"]*)"\s*(?:,|$)')


def unit() -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None, comment_prefixes=("#", ";"))
    cp.optionxform = str  # keys are case-sensitive
    cp.read_string(UNIT.read_text(encoding="utf-8"))
    return cp


def rules() -> list[dict[str, tuple[str, str]]]:
    """Every rule of the rules file as {key: (operator, value)}; a line that does not parse fails."""
    out = []
    for n, line in enumerate(RULES.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        pairs = RULE_KEY.findall(line)
        assert "".join(m.group(0) for m in RULE_KEY.finditer(line)).strip() == line.strip(), \
            f"{RULES.name}:{n} does not parse as KEY OP \"VALUE\", ...: {line}"
        out.append({k: (op, v) for k, op, v in pairs})
    return out


def exec_start() -> list[str]:
    return shlex.split(unit()["Service"]["ExecStart"])


def test_unit_verifies_with_systemd(tmp_path):
    analyze = shutil.which("systemd-analyze")
    assert analyze, "systemd-analyze not found (Debian: apt-get install systemd; .ci/setup installs it)"
    clmr = Path(sys.executable).parent / "clmr"
    assert clmr.exists(), f"{clmr}: the checkout's clmr command is not installed (pip install -e .)"
    text = UNIT.read_text(encoding="utf-8").replace(exec_start()[0], str(clmr))  # an executable that exists
    probe = tmp_path / UNIT.name
    probe.write_text(text, encoding="utf-8")
    run = subprocess.run([analyze, "verify", str(probe)], capture_output=True, text=True, timeout=60)
    about_unit = [line for line in (run.stdout + run.stderr).splitlines() if UNIT.name in line]
    assert run.returncode == 0 and not about_unit, run.stdout + run.stderr


def test_unit_runs_clmr_run_disarmed_with_the_rules_port():
    argv = exec_start()
    assert Path(argv[0]).name == "clmr" and argv[1] == "run", argv
    parser = argparse.ArgumentParser(prog="clmr run")
    run_command.configure(parser)
    args = parser.parse_args(argv[2:])  # SystemExit: an option clmr run does not have
    assert not args.arm, "the unit must not arm: an operator does (a drop-in adds --arm)"
    assert args.config and Path(args.config).is_absolute(), "the unit names its robot.toml"
    mega = {name for name in BOARDS.values() if "mega" in name}
    assert args.port in {f"/dev/{name}" for name in mega}, f"{args.port}: not the Mega's stable name"


def test_unit_restarts_has_realtime_limit_and_dialout():
    service = unit()["Service"]
    assert service.get("Restart") in ("on-failure", "always", "on-abnormal"), service.get("Restart")
    assert int(service["LimitRTPRIO"]) >= 50, "[loop] realtime_priority = 50 needs LimitRTPRIO >= 50"
    assert "dialout" in service.get("SupplementaryGroups", "").split(), "the user must be in dialout"
    assert service.get("User") not in (None, "", "root"), "run as a user of its own, not root"


@pytest.mark.parametrize("key", ["SUBSYSTEM", "ATTRS{idVendor}", "ATTRS{idProduct}", "SYMLINK"])
def test_every_rule_has(key):
    found = rules()
    assert found, "no rules"
    for rule in found:
        assert key in rule, f"a rule without {key}: {rule}"


def test_rules_match_tty_and_add_a_link():
    for rule in rules():
        assert rule.get("SUBSYSTEM") == ("==", "tty"), rule
        assert rule.get("SYMLINK", ("",))[0] == "+=", f"SYMLINK+= (= would drop the other links): {rule}"


def test_rules_name_every_board_once():
    names: dict[tuple[str, str], set[str]] = {}
    for rule in rules():
        ids = (rule["ATTRS{idVendor}"][1], rule["ATTRS{idProduct}"][1])
        names.setdefault(ids, set()).add(rule["SYMLINK"][1])
    for ids, name in BOARDS.items():
        assert names.get(ids) == {name}, f"{ids[0]}:{ids[1]} must be /dev/{name} only, is {names.get(ids)}"
    assert {n for ns in names.values() for n in ns} == set(BOARDS.values())
