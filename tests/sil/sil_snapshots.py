"""What a SIL device's ``snapshot()`` says about its outputs (shared by the SIL test modules)."""

from __future__ import annotations

from tests.support.stop_races import moving


def driving(snap: dict) -> bool:
    """Armed, the drive bridge neither coasting nor braking, and a drive duty above 5 %."""
    return snap["armed"] and moving(snap)


def stopped(snap: dict) -> bool:
    """The bridges coast or brake, or both duties are zero."""
    out = snap["outputs"]
    return out["coast"] or out["brake"] or (out["drive_duty"] == 0 and out["steer_duty"] == 0)

