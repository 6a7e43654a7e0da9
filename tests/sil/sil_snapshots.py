"""What a SIL device's ``snapshot()`` says about its outputs (shared by the SIL test modules)."""

from __future__ import annotations


def driving(snap: dict) -> bool:
    """Armed, the drive bridge neither coasting nor braking, and a drive duty above 5 %."""
    return snap["armed"] and moving(snap)


def stopped(snap: dict) -> bool:
    """The bridges coast or brake, or both duties are zero."""
    out = snap["outputs"]
    return out["coast"] or out["brake"] or (out["drive_duty"] == 0 and out["steer_duty"] == 0)


def moving(snap: dict) -> bool:
    """The drive bridge neither coasting nor braking, at a duty above 5 % (any board's snapshot: the
    SIL device's or the firmware rig's, which has no ``armed``)."""
    out = snap["outputs"]
    return not out["coast"] and not out["brake"] and abs(out["drive_duty"]) > 0.05
