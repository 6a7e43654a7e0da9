"""Seeded disturbance of Section 4.2, applied to the control torque.

``T_applied,i = T_i + m_i (r_i(t) + p T_i)``: a random amplitude ``r_i`` uniform in
``[−amplitude, amplitude]`` (N for the drive channel, N m for steering; 0.4 in the paper) plus a
fixed fraction ``p`` of the control torque (40 %). ``r`` is held for ``hold`` seconds (0.1 s, the
default sample time of Simulink's random-number blocks; the paper does not give it). ``m`` is
the channel mask of errata.md: ``both`` (the literal reading) or ``drive`` (drive channel only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jetson.config import bounded

CHANNELS = ("both", "drive")


@dataclass(frozen=True)
class DisturbanceConfig:
    """Parameters of the Section 4.2 disturbance."""

    amplitude: float = bounded(0.4, 0.0, 1e3, doc="random amplitude bound (N, N m)")
    proportional: float = bounded(0.4, -1.0, 10.0, doc="fraction of the control torque added")
    hold: float = bounded(0.1, 0.0, 100.0, lo_open=True, unit="s", doc="random value hold time")


class Disturbance:
    """Disturbance for ``runs`` runs (seeds), precomputed over ``duration``."""

    def __init__(self, cfg: DisturbanceConfig, channels: str, seeds, duration: float, enabled: bool = True):
        if channels not in CHANNELS:
            raise ValueError(f"disturbance channels must be one of {CHANNELS}, got {channels!r}")
        self.enabled = enabled
        self.hold = cfg.hold
        self.p = cfg.proportional if enabled else 0.0
        self.mask = (1.0, 1.0 if channels == "both" else 0.0) if enabled else (0.0, 0.0)
        n = int(math.ceil(duration / cfg.hold)) + 2
        cols = [
            np.random.default_rng(int(s)).uniform(-cfg.amplitude, cfg.amplitude, size=(n, 2)) for s in seeds
        ]
        self.r = np.stack(cols, axis=1)  # (intervals, runs, 2)
        self._r_drive = self.r[:, :, 0] * self.mask[0]
        self._r_steer = self.r[:, :, 1] * self.mask[1]
        # one run: the same values as Python floats (no numpy indexing per step)
        self._r_one = list(zip(self._r_drive[:, 0].tolist(), self._r_steer[:, 0].tolist(), strict=True))

    def random_part(self, t: float, scalar: bool):
        """``(m_1 r_1, m_2 r_2)`` at time ``t`` (floats if ``scalar`` else arrays of runs)."""
        i = int(t / self.hold + 1e-9)  # guard against t = k*hold landing a hair below
        if scalar:
            return self._r_one[i]
        return self._r_drive[i], self._r_steer[i]

    def gains(self):
        """``(1 + m_1 p, 1 + m_2 p)``: the multiplicative part."""
        return 1.0 + self.mask[0] * self.p, 1.0 + self.mask[1] * self.p
