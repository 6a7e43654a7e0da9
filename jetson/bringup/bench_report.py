"""The bench checklist's results: one line per check, PASS/FAIL and its figure; markdown and JSON.

A check that this robot cannot do (no battery sense for the motor model, no link to start with)
is ``UNAVAILABLE``, said as such and never counted as passed: the checklist passes only when every
check has passed.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

PASS, FAIL, UNAVAILABLE = "PASS", "FAIL", "UNAVAILABLE"


@dataclass
class CheckResult:
    """One check: its name, status, the measured figure, the criterion it was held to, and why."""

    name: str
    status: str
    figure: str
    criterion: str
    detail: str = ""
    values: dict[str, Any] = field(default_factory=dict)  # the measured numbers (JSON)

    @property
    def passed(self) -> bool:
        return self.status == PASS

    def line(self) -> str:
        why = f"  ({self.detail})" if self.detail else ""
        return f"{self.status:<11} {self.name:<9} {self.figure}   [{self.criterion}]{why}"


def judged(name: str, ok: bool, figure: str, criterion: str, detail: str = "", **values: Any) -> CheckResult:
    """A result that passes when ``ok``."""
    return CheckResult(name, PASS if ok else FAIL, figure, criterion, detail, values)


@dataclass
class Report:
    """The whole checklist of one bench run."""

    port: str
    config: str
    checks: list[CheckResult] = field(default_factory=list)
    started_utc: str = field(default_factory=lambda: time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    mcu: dict[str, Any] = field(default_factory=dict)  # firmware, capabilities, config applied
    interrupted: bool = False  # Ctrl-C or SIGTERM before the last check

    @property
    def passed(self) -> bool:
        return bool(self.checks) and not self.interrupted and all(c.passed for c in self.checks)

    def verdict(self) -> str:
        failed = [c.name for c in self.checks if c.status == FAIL]
        missing = [c.name for c in self.checks if c.status == UNAVAILABLE]
        if self.passed:
            return f"bench: all {len(self.checks)} checks passed"
        parts = ([f"failed: {', '.join(failed)}"] if failed else []) + \
            ([f"not possible here: {', '.join(missing)}"] if missing else []) + \
            (["interrupted"] if self.interrupted else [])
        return "bench: NOT passed (" + "; ".join(parts) + ")"

    def text(self) -> str:
        return "\n".join([*(c.line() for c in self.checks), self.verdict()])

    def as_dict(self) -> dict[str, Any]:
        return {"port": self.port, "config": self.config, "started_utc": self.started_utc, "mcu": self.mcu,
                "passed": self.passed, "interrupted": self.interrupted,
                "checks": [asdict(c) for c in self.checks]}

    def markdown(self) -> str:
        rows = [f"| {c.name} | **{c.status}** | {c.figure} | {c.criterion} | {c.detail} |"
                for c in self.checks]
        mcu = ", ".join(f"{k} {v}" for k, v in self.mcu.items())
        return "\n".join([
            f"# Bench checklist: {self.port}", "",
            f"Started {self.started_utc}; config {self.config}.", "", f"MCU: {mcu or 'no link'}.", "",
            "| check | status | figure | criterion | detail |", "| --- | --- | --- | --- | --- |", *rows, "",
            self.verdict(), ""])

    def write(self, folder: Path) -> tuple[Path, Path]:
        """``bench.md`` and ``bench.json`` in ``folder`` (created)."""
        folder.mkdir(parents=True, exist_ok=True)
        md, js = folder / "bench.md", folder / "bench.json"
        md.write_text(self.markdown())
        js.write_text(json.dumps(self.as_dict(), indent=2) + "\n")
        return md, js
