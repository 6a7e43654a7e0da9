"""The ``clmr`` command line.

One table names every subcommand and the module that owns it. A command module exposes
``configure(parser)`` (adds its arguments) and ``main(args) -> int``; it is imported only when
its command runs, so ``clmr run`` on the robot never imports the simulator or the cloud tools.
An OSError that reaches the dispatcher (an unwritable ``--out``, an address in use) is one line
on stderr and exit status 1, never a traceback.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import sys
from collections.abc import Sequence

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("sim.cli", "simulate one closed-loop scenario (or a batch of seeds)"),
    "paper": ("sim.paper", "reproduce Section 4 of the paper: Tables 4-5 and Figs. 6-18"),
    "sil": ("sim.sil", "software-in-the-loop demo: SIL device and runtime over a real pty"),
    "device": ("sim.device.cli", "start the SIL device alone and print its serial port path"),
    "run": ("jetson.runtime.cli", "run the controller against a serial port (robot or bench)"),
    "rtdb": ("sim.rtdb.cli", "local Firebase Realtime Database (REST protocol) on loopback"),
    "telemetry": ("jetson.telemetry.cli", "tail or export telemetry from a Realtime Database"),
}


def _top_parser() -> argparse.ArgumentParser:
    lines = "\n".join(f"  {name:<10} {text}" for name, (_, text) in COMMANDS.items())
    return argparse.ArgumentParser(
        prog="clmr",
        description="Car-like mobile robot stack (Adaptive-NFTSMC).",
        epilog=f"commands:\n{lines}\n\nRun 'clmr COMMAND --help' for a command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    top = _top_parser()
    if not argv or argv[0] in ("-h", "--help"):
        top.print_help()
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        top.error(f"unknown command {name!r} (choose from {', '.join(COMMANDS)})")
    module_name, text = COMMANDS[name]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=f"clmr {name}", description=text)
    module.configure(parser)
    args = parser.parse_args(rest)
    try:
        return int(module.main(args) or 0)
    except KeyboardInterrupt:
        print(f"clmr {name}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"clmr {name}: {os_error_line(exc)}", file=sys.stderr)
        return 1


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
