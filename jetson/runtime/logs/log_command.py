"""``clmr log``: check and repair run folders (on the robot, after a run that did not end).

    clmr log check runs/20260101T120000Z-run     # one line per file; exit 0 only if complete
    clmr log repair runs/20260101T120000Z-run    # torn CSV tail, indexed run.mcap, summary.json

Exit status (both): 0 the folder is complete (check) or was repaired (repair); 1 check: something
needs a repair, repair: a part could not be repaired (the line says which); 2 not a run folder;
3 the folder's run is alive (another ``clmr run`` holds it). With several folders, the highest.
``clmr run`` repairs the unfinished folders beside its own at start, in one line.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from jetson.runtime.logs.run_folder import check, repair


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", required=True)
    for name, text in (("check", "say what is wrong with a run folder, one line per file (exit 0: complete)"),
                       ("repair", "repair a run folder whose run did not end (killed, a full disk)")):
        q = sub.add_parser(name, help=text, description=text)
        q.add_argument("folders", nargs="+", type=Path, metavar="DIR", help="run folder(s)")


def main(args: argparse.Namespace) -> int:
    worst = 0
    act = check if args.action == "check" else repair
    for folder in args.folders:
        code, lines = act(folder)
        prefix = f"{folder}: " if len(args.folders) > 1 else ""
        for line in lines:
            print(prefix + line)
        worst = max(worst, code)
    return worst
