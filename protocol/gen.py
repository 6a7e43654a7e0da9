"""Writes the files generated from the message table; ``--check`` fails when one is stale.

    python -m protocol.gen           # regenerate
    python -m protocol.gen --check   # exit 1 (and name the file) if a generated file differs

Outputs (paths relative to the repository): the C++ header of the firmware, the MicroPython
module of the ESP32, the generated tables of protocol/PROTOCOL.md (between its markers), the page's
names of the flags and codes and the database layout (``web/js/protocol_flags.js``), the ESP32's
database layout (``esp32/db_layout.py``) and the default robot id of its config (one line of
``esp32/fwd_config.py``). The configuration documents (robot.toml, the key
tables of the READMEs) have a sibling generator, ``python -m sim.gen_config``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, Dict

from . import gen_cpp, gen_doc, gen_mpy, gen_web

REPO = Path(__file__).resolve().parent.parent
CPP_HEADER = Path("arduino/clmr_firmware/src/protocol/clmr_protocol.h")
MPY_MODULE = Path("esp32/clmr_protocol.py")
DOC = Path("protocol/PROTOCOL.md")
WEB_NAMES = Path("web/js/protocol_flags.js")
ESP32_CONFIG = Path("esp32/fwd_config.py")
ESP32_LAYOUT = Path("esp32/db_layout.py")


def targets(repo: Path = REPO) -> dict[Path, Callable[[str], str]]:
    """Generated file -> function of its current text returning its wanted text."""
    return {
        CPP_HEADER: lambda _old: gen_cpp.render(),
        MPY_MODULE: lambda _old: gen_mpy.render(),
        DOC: gen_doc.splice,
        WEB_NAMES: lambda _old: gen_web.render(),
        ESP32_CONFIG: gen_web.splice_robot_id,
        ESP32_LAYOUT: lambda _old: gen_web.render_mpy_layout(),
    }


Targets = Dict[Path, Callable[[str], str]]  # typing's: run-time subscripts of dict need 3.9


def run(check: bool, repo: Path = REPO, made: Targets | None = None) -> list[Path]:
    """Regenerate (or with ``check`` only compare) ``made`` (default: :func:`targets`); returns the
    files that were (or would be) changed."""
    changed = []
    for rel, make in (targets(repo) if made is None else made).items():
        path = repo / rel
        old = path.read_text(encoding="utf-8") if path.exists() else ""
        new = make(old)
        if new != old:
            changed.append(rel)
            if not check:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(new, encoding="utf-8")
    return changed


def main(argv: list[str] | None = None, prog: str = "protocol.gen", made: Targets | None = None,
         about: str = __doc__.splitlines()[0]) -> int:
    """The command line of a generator: regenerate ``made`` (default: this module's targets)."""
    parser = argparse.ArgumentParser(prog=f"python -m {prog}", description=about)
    parser.add_argument("--check", action="store_true", help="only check that generated files are fresh")
    args = parser.parse_args(argv)
    changed = run(args.check, made=made)
    for rel in changed:
        verb = "stale" if args.check else "wrote"
        print(f"{prog}: {verb} {rel}", file=sys.stderr if args.check else sys.stdout)
    if args.check and changed:
        print(f"{prog}: run `python -m {prog}` and commit the result", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
