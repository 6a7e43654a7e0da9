"""The wheel's build step: ships the data files the installed commands read (metadata: pyproject.toml).

The firmware headers (``arduino/clmr_firmware/src/**/*.h``, read by ``sim/device/fw_headers.py``:
the SIL device's constants) and the database rules (``esp32/database.rules.json``, read by
``clmr rtdb``) live outside the Python packages; they stay the one definition in the checkout and
are copied verbatim into the built packages (``sim/device/firmware_src/``, ``sim/rtdb/``) so that
the same readers parse the same text in an installed wheel. An editable install reads the
checkout's files directly and copies nothing.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
# (folder in the checkout, files in it, folder inside the built packages)
SHIPPED = (
    ("arduino/clmr_firmware/src", "**/*.h", "sim/device/firmware_src"),
    ("esp32", "database.rules.json", "sim/rtdb"),
)


def shipped_files(root: Path = ROOT) -> list[tuple[Path, str]]:
    """(source file, its path inside the built packages) of every shipped data file."""
    out = []
    for folder, pattern, dest in SHIPPED:
        files = sorted((root / folder).glob(pattern))
        if not files:
            raise FileNotFoundError(f"{folder}/{pattern}: nothing to ship (the build needs the checkout)")
        out += [(f, f"{dest}/{f.relative_to(root / folder).as_posix()}") for f in files]
    return out


class BuildPyWithData(build_py):
    """build_py, then the shipped data files copied into the build tree (not for editable installs)."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        for src, rel in shipped_files():
            target = Path(self.build_lib) / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)


setup(cmdclass={"build_py": BuildPyWithData})
