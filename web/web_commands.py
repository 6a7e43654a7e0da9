"""The ``clmr`` commands of the monitoring tools (``clmr.commands`` entry points in pyproject.toml).

Like :mod:`sim.commands`: the dispatcher (:mod:`jetson.cli`) loads only this small table, and
imports a command's module only when it runs.
"""

from __future__ import annotations

from jetson.cli import Command

telemetry = Command("web.telemetry.telemetry_command", "tail or export telemetry from a Realtime Database")
