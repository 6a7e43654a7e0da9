"""robot.toml written as a person keeps it (jetson/runtime/configuration/config_write.py, ``clmr config``):
an overlay merged with the comments kept, checked before writing, a dated backup, the diff shown."""

from __future__ import annotations

import pytest

from jetson.cli import main
from jetson.config import ConfigError
from jetson.runtime.configuration.config_write import merged_text, write_merged
from jetson.runtime.configuration.robot_config import load_robot_config

pytestmark = pytest.mark.unit

ROBOT = """# our robot, measured 2026-12-20
[robot]
L = 0.3  # axle to axle

[encoders.drive]
cpr = 256  # the old encoder
"""


def test_an_overlay_is_merged_with_the_comments_kept():
    overlay = {"encoders": {"drive": {"cpr": 512, "invert": True}}, "imu": {"mount_yaw_deg": 90.0}}
    text = merged_text(ROBOT, overlay)
    assert "# our robot, measured 2026-12-20" in text and "# axle to axle" in text
    assert "cpr = 512" in text and "invert = true" in text
    assert "[imu]" in text and "mount_yaw_deg = 90.0" in text
    assert text.index("[robot]") < text.index("[encoders.drive]") < text.index("[imu]")  # the file's order


def test_write_merged_backs_up_shows_the_diff_and_the_runtime_reads_the_result(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text(ROBOT)
    diff, backup = write_merged(path, {"encoders": {"drive": {"cpr": 512}}})
    assert "-cpr = 256  # the old encoder" in diff and "+cpr = 512  # the old encoder" in diff
    assert backup is not None and backup.read_text() == ROBOT and backup.name.startswith("robot.toml.")
    assert load_robot_config(path).encoders.drive.cpr == 512
    assert write_merged(path, {"encoders": {"drive": {"cpr": 512}}}) == ("", None)  # no change: no backup


@pytest.mark.parametrize("overlay, needle", [
    ({"robot": {"L": -1.0}}, "robot.L"),
    ({"loop": {"rate_hz": 0}}, "loop.rate_hz"),
    ({"nonsense": {"x": 1}}, "nonsense"),
])
def test_a_merge_that_does_not_load_writes_nothing(tmp_path, overlay, needle):
    path = tmp_path / "robot.toml"
    path.write_text(ROBOT)
    with pytest.raises(ConfigError, match=needle):
        write_merged(path, overlay)
    assert path.read_text() == ROBOT and list(tmp_path.iterdir()) == [path]  # no backup, no temporary


def test_clmr_config_show_diff_and_merge(tmp_path, capsys):
    base, over = tmp_path / "robot.toml", tmp_path / "calibrate-encoders.toml"
    base.write_text(ROBOT)
    over.write_text("[encoders.drive]\ncpr = 1024\n")
    assert main(["config", "show", "--config", str(base), "--config", str(over)]) == 0
    shown = capsys.readouterr().out
    assert "cpr = 1024" in shown and "[pose_filter]" in shown and "rate_hz = 100.0" in shown  # defaults too
    assert main(["config", "diff", str(base), str(over)]) == 1
    assert "encoders.drive.cpr: 256 -> 1024" in capsys.readouterr().out
    assert main(["config", "merge", str(base), str(over)]) == 0  # a dry run: the diff, nothing written
    assert "+cpr = 1024" in capsys.readouterr().out and "cpr = 256" in base.read_text()
    assert main(["config", "merge", str(base), str(over), "--write"]) == 0
    assert "written:" in capsys.readouterr().out and "cpr = 1024  # the old encoder" in base.read_text()
    over.write_text("[encoders.drive]\ncpr = -5\n")
    assert main(["config", "merge", str(base), str(over), "--write"]) == 2
    assert "encoders.drive.cpr" in capsys.readouterr().err and "cpr = 1024" in base.read_text()
