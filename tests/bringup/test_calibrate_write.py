"""``clmr calibrate ... --write ROBOT_TOML``: a procedure's overlay merged into the robot's file (its
comments kept, a backup made); a result with a fault, or a partial one, never written."""

from __future__ import annotations

import pytest

from jetson.bringup import calibrate_command
from jetson.bringup.calibrate_common import CalibrationError, Report
from jetson.runtime.configuration.robot_config import load_robot_config
from tests.bringup.conftest import calibrate_args

pytestmark = pytest.mark.unit

ROBOT = "# measured on the bench\n[encoders.drive]\ncpr = 256  # before\n"


def found(faults: list[str] | None = None) -> Report:
    r = Report("encoders", lines=["drive: 512 counts per turn"], faults=faults or [])
    r.set("encoders.drive.cpr", 512)
    return r


def run_main(monkeypatch, tmp_path, result) -> int:
    def fake_run(args, op=None, log=print):
        if isinstance(result, Exception):
            raise result
        return result

    monkeypatch.setattr(calibrate_command, "run", fake_run)
    args = calibrate_args("encoders", "--port", "x", "--write", str(tmp_path / "robot.toml"))
    return calibrate_command.main(args)


def test_the_overlay_is_written_with_the_comments_kept(monkeypatch, tmp_path, capsys):
    (tmp_path / "robot.toml").write_text(ROBOT)
    assert run_main(monkeypatch, tmp_path, found()) == 0
    out = capsys.readouterr().out
    assert "+cpr = 512  # before" in out and "written:" in out
    text = (tmp_path / "robot.toml").read_text()
    assert "# measured on the bench" in text
    assert load_robot_config(tmp_path / "robot.toml").encoders.drive.cpr == 512
    assert len(list(tmp_path.glob("robot.toml.*.bak"))) == 1


@pytest.mark.parametrize("result", [found(["drive encoder: one channel dead"]),
                                    CalibrationError("stopped: the link was lost")])
def test_a_fault_or_a_stopped_procedure_writes_nothing(monkeypatch, tmp_path, capsys, result):
    if isinstance(result, CalibrationError):
        result.report = found()  # what it had found before it stopped
    (tmp_path / "robot.toml").write_text(ROBOT)
    assert run_main(monkeypatch, tmp_path, result) != 0
    assert (tmp_path / "robot.toml").read_text() == ROBOT and not list(tmp_path.glob("*.bak"))
