"""The bench's one retry (jetson/bringup/bench_command.run_check): a move that a loaded host's stop
interrupted (RESUMABLE: a late feedback or command) is done again once and says so; a stop that is a
finding (a trip, an e-stop) and a check that is not a move are never done again."""

from __future__ import annotations

import pytest

from jetson.bringup import bench_command
from jetson.bringup.bench_checks import BenchSettings, failed
from jetson.bringup.bench_report import judged
from jetson.bringup.session import MoveStopped

pytestmark = pytest.mark.unit


class Attempts:
    """A check whose attempts end as ``outcomes`` says (a stop's reason, or None: it passes)."""

    def __init__(self, *outcomes: str | None) -> None:
        self.outcomes = list(outcomes)
        self.calls = 0

    def __call__(self, session, settings):
        reason = self.outcomes[self.calls]
        self.calls += 1
        if reason is None:
            return judged("speed", True, "0.293 m/s vs model 0.298 m/s", "within 5 %", speed=0.293)
        return failed("speed", "within 5 %", MoveStopped(f"stopped during the move ({reason})", reason))


class Disarms:
    def __init__(self) -> None:
        self.disarmed = 0

    def disarm(self) -> None:
        self.disarmed += 1


def run(monkeypatch, name: str, check: Attempts):
    monkeypatch.setitem(bench_command.CHECKS, name, check)
    session, said = Disarms(), []
    result = bench_command.run_check(session, BenchSettings(), name, said.append)  # type: ignore[arg-type]
    return result, session.disarmed, said


def test_a_move_a_stale_feedback_stopped_is_done_again_and_says_so(monkeypatch):
    check = Attempts("stale_feedback", None)
    result, disarmed, said = run(monkeypatch, "speed", check)
    assert (check.calls, disarmed) == (2, 2) and result.passed
    assert "first attempt stopped (stale_feedback" in result.detail
    assert result.values == {"speed": 0.293, "first_attempt_stopped": "stale_feedback"}
    assert said == ["bench: speed: the move stopped (stale_feedback); once more"]


def test_only_once(monkeypatch):
    check = Attempts("mcu_watchdog", "outage")
    result, _, _ = run(monkeypatch, "speed", check)
    assert check.calls == 2 and not result.passed and result.values["stopped"] == "outage"


FINDINGS = [("speed", "speed_limit"), ("speed", "estop"), ("latency", "stale_feedback")]


@pytest.mark.parametrize("name, reason", FINDINGS)
def test_a_finding_or_a_check_that_is_not_a_move_is_not_done_again(monkeypatch, name, reason):
    check = Attempts(reason, None)
    result, _, said = run(monkeypatch, name, check)
    assert check.calls == 1 and not result.passed and said == []
