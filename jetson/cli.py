"""The ``clmr`` command line.

The robot's own command, ``run``, is registered here; every other command (the simulator's, the
local database's, the telemetry tools') is found through the ``clmr.commands`` entry points of the
installed distributions (pyproject.toml), so this dispatcher names no module outside ``jetson``
and a robot install without ``sim/`` still gives ``clmr run``. An entry point loads a
:class:`Command` (its module and one-line help) from a small registry module, e.g.
``sim.commands``; the command module itself exposes ``configure(parser)`` (adds its arguments)
and ``main(args) -> int`` and is imported only when its command runs, so ``clmr run`` on the
robot never imports the simulator or the cloud tools. A command whose package is not installed
is refused in one line (exit status 1). An OSError that reaches the dispatcher (an unwritable
``--out``, an address in use) is one line on stderr and exit status 1, never a traceback.

``--config`` may be given several times (robot.toml, then overlays on it, the later file winning:
:mod:`jetson.runtime.configuration.config_files`). The bring-up commands and ``clmr device`` define it
so themselves; for :data:`SEVERAL_CONFIGS` the dispatcher puts that option in place of the command's
own, as those read their robot.toml only through ``load_robot_config``, which merges the files.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import importlib.metadata
import sys
from collections.abc import Sequence
from typing import NamedTuple, NoReturn

ENTRY_POINT_GROUP = "clmr.commands"
# The order of the top-level help (commands not named here follow in the order found).
ORDER = ("sim", "paper", "robustness", "sil", "device", "run", "log", "calibrate", "bench", "jog", "ros",
         "rtdb", "telemetry")
# Commands whose one-file --config (a robot.toml) the dispatcher makes repeatable.
SEVERAL_CONFIGS = ("run", "sil", "ros", "reset")


class Command(NamedTuple):
    """One subcommand: the module that owns it and its one-line help."""

    module: str
    help: str


class Missing(NamedTuple):
    """A registered command whose registry or module cannot be imported here (its package is absent)."""

    module: str
    help: str
    reason: str


# The robot's commands: always there, whatever else is installed.
ROBOT_COMMANDS: dict[str, Command] = {
    "run": Command("jetson.runtime.run_command", "run the controller against a serial port (robot or bench)"),
    "calibrate": Command("jetson.bringup.calibrate_command",
                         "on blocks: measure encoders, steering and motors; print a robot.toml overlay"),
    "bench": Command("jetson.bringup.bench_command",
                     "on blocks: the bring-up checklist against a Mega (or a stand-in)"),
    "jog": Command("jetson.bringup.jog_command", "on blocks: keyboard teleop at bounded speed"),
    "reset": Command("jetson.runtime.reset_command", "reset a latched e-stop (a runtime's, or the Mega's)"),
    "config": Command("jetson.runtime.configuration.config_command",
                      "the config in force (show), two compared (diff), overlays merged into robot.toml"),
    "ros": Command("jetson.ros.ros_command", "the ROS node: /cmd_vel in; /odom, tf, /diagnostics out"),
    "log": Command("jetson.runtime.logs.log_command",
                   "check or repair a run folder (a killed run, a full disk)"),
}


def commands() -> dict[str, Command | Missing]:
    """Every subcommand: the robot's own, then those registered under :data:`ENTRY_POINT_GROUP`."""
    found: dict[str, Command | Missing] = dict(ROBOT_COMMANDS)
    for ep in entry_points(ENTRY_POINT_GROUP):
        if ep.name in found:
            continue
        try:
            found[ep.name] = Command(*ep.load())
        except ImportError as exc:
            package = exc.name or ep.value.split(":")[0]
            found[ep.name] = Missing(ep.value, "(not installed here)", f"needs the package {package!r}")
    rank = {name: i for i, name in enumerate(ORDER)}
    return dict(sorted(found.items(), key=lambda item: rank.get(item[0], len(ORDER))))


def entry_points(group: str) -> list:
    """The entry points of ``group``; Python 3.8/3.9 (JetPack 5) lack ``entry_points(group=)``."""
    if sys.version_info >= (3, 10):
        return list(importlib.metadata.entry_points(group=group))
    return list(importlib.metadata.entry_points().get(group, ()))


def _top_parser(table: dict[str, Command | Missing]) -> argparse.ArgumentParser:
    lines = "\n".join(f"  {name:<10} {cmd.help}" for name, cmd in table.items())
    return argparse.ArgumentParser(
        prog="clmr",
        description="Car-like mobile robot stack (Adaptive-NFTSMC).",
        epilog=f"commands:\n{lines}\n\nRun 'clmr COMMAND --help' for a command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    table = commands()
    top = _top_parser(table)
    if not argv or argv[0] in ("-h", "--help"):
        top.print_help()
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in table:
        top.error(f"unknown command {name!r} (choose from {', '.join(table)})")
    command = table[name]
    module = _load(name, command)
    if module is None:
        return 1
    several = name in SEVERAL_CONFIGS  # their --config is added again after configure(): the later wins
    parser = OneLineParser(prog=f"clmr {name}", description=command.help,
                           conflict_handler="resolve" if several else "error")
    module.configure(parser)
    if several:
        several_configs(parser)
    args = parser.parse_args(rest)
    try:
        return int(module.main(args) or 0)
    except KeyboardInterrupt:
        print(f"clmr {name}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"clmr {name}: {os_error_line(exc)}", file=sys.stderr)
        return 1


class OneLineParser(argparse.ArgumentParser):
    """A command's options: a bad one is one line on stderr and exit status 2 (no usage block)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def several_configs(parser: argparse.ArgumentParser) -> None:
    """Put the repeatable ``--config`` in place of the parser's one-file option, its help kept (the
    parser's ``conflict_handler="resolve"`` drops the old one)."""
    from jetson.runtime.configuration.config_files import ConfigFiles, add_config_argument

    old = next((a for a in parser._actions if "--config" in a.option_strings), None)
    if old is not None and not isinstance(old, ConfigFiles):
        add_config_argument(parser, old.help)


def _load(name: str, command: Command | Missing):
    """The command's module, or None after one line on stderr when its package is not installed."""
    reason = command.reason if isinstance(command, Missing) else ""
    if not reason:
        try:
            return importlib.import_module(command.module)
        except ImportError as exc:
            if exc.name is None or not command.module.startswith(exc.name):
                raise  # a broken install of a present package: its traceback is the diagnosis
            reason = f"needs the package {exc.name!r}"
    print(f"clmr {name}: not available in this install ({reason}; "
          f"a full install: pip install -e '.[all]')", file=sys.stderr)
    return None


def os_error_line(exc: OSError) -> str:
    """One line for an OSError: the file it concerns, the OS's reason, and a hint where there is one."""
    why = exc.strerror or str(exc)
    where = f"{exc.filename}: " if exc.filename else ""
    hint = {errno.EADDRINUSE: " (another process uses that port: pick another, or 0 for any free one)",
            errno.EACCES: " (no permission: choose a folder you can write)",
            errno.EROFS: " (read-only file system: choose another folder)"}.get(exc.errno or 0, "")
    return f"{where}{why}{hint}"


if __name__ == "__main__":
    sys.exit(main())
