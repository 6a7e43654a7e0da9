"""The simulator's ``clmr`` commands (the monitoring tools' are in :mod:`web.web_commands`).

Each name is a ``clmr.commands`` entry point in pyproject.toml pointing at a :class:`~jetson.cli.Command`
here; the dispatcher (:mod:`jetson.cli`) loads only this small table to list and find them, and
imports a command's module only when it runs.
"""

from __future__ import annotations

from jetson.cli import Command

sim = Command("sim.sim_command", "simulate one closed-loop scenario (or a batch of seeds)")
robustness = Command("sim.robustness.robustness_command",
                     "Monte Carlo robustness study over plant, sensor, delay and rate (Dask)")
paper = Command("sim.paper", "reproduce Section 4 of the paper: Tables 4-5 and Figs. 6-18")
sil = Command("sim.sil", "software-in-the-loop demo: SIL device and runtime over a real pty")
device = Command("sim.device.device_command", "start the SIL device alone and print its serial port path")
rtdb = Command("sim.rtdb.rtdb_command", "local Firebase Realtime Database (REST protocol) on loopback")
