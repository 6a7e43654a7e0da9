"""Where the checkout is, and the environment a test's subprocess runs this checkout's code with."""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def repo_env(**extra: str) -> dict[str, str]:
    """This process's environment with PYTHONPATH set to the checkout (plus ``extra`` variables)."""
    return dict(os.environ, PYTHONPATH=str(REPO), **extra)
