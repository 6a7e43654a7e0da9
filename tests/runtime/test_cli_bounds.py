"""Numbers on the command line go through the bounds of their config keys: a flag that is not finite,
negative where it may not be, or out of range is one line and exit status 2, before anything starts
(issue: ``clmr run --duration inf`` ended in a traceback, ``nan`` drove on past 25 s)."""

from __future__ import annotations

import pytest

from jetson import cli

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("argv", [
    ["run", "--port", "x", "--duration", "inf"],
    ["run", "--port", "x", "--duration", "nan"],
    ["run", "--port", "x", "--duration", "-1"],
    ["run", "--port", "x", "--duration", "1e300"],
    ["run", "--port", "x", "--rate", "0"],
    ["run", "--port", "x", "--rate", "nan"],
    ["run", "--port", "x", "--udp", "70000"],
    ["calibrate", "encoders", "--port", "x", "--duty", "5"],
    ["calibrate", "motors", "--port", "x", "--rate", "inf"],
    ["calibrate", "encoders", "--port", "x", "--turns", "-2"],
    ["jog", "--port", "x", "--max-duty", "2"],
    ["jog", "--port", "x", "--key-timeout", "nan"],
    ["bench", "--port", "x", "--watchdog-ms", "0"],
    ["bench", "--port", "x", "--duty", "-0.1"],
    ["reset", "--port", "x", "--bogus"],
])
def test_an_out_of_range_number_is_one_line_and_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1, err
    assert err[0].startswith(f"clmr {argv[0]}: error: ")


def test_a_robot_toml_that_is_not_utf8_is_a_config_error(tmp_path, capsys):
    bad = tmp_path / "robot.toml"
    bad.write_bytes(b"[loop]\nrate_hz = 100  # \xff\xfe\n")
    assert cli.main(["run", "--port", "x", "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not UTF-8" in err[0] and str(bad) in err[0]


def test_numbers_in_range_still_parse(capsys):
    from jetson.config import arg_of, arg_range
    from jetson.runtime.configuration.settings import LoopConfig

    assert arg_of(LoopConfig, "duration_s")("0") == 0.0 and arg_of(LoopConfig, "duration_s")("25") == 25.0
    assert arg_range(0, 1, lo_open=True)("1") == 1.0
    assert arg_range(0, 10, integer=True)("7") == 7
