"""A simulated motion-capture system: the plant's true pose, sampled, noisy and late, sent to the
runtime's pose-fix input as UDP JSON (``{"pose": {...}}``, :mod:`jetson.runtime.nav.pose_fix_input`).

Every ``1 / hz`` s a thread takes the plant's true pose (``dev.snapshot()``: the SIL device's, the
simavr board's), stamps it with the Unix time of the snapshot (the midpoint of the call, as a
mocap stamps its frame's exposure), adds Gaussian noise (``sigma_m`` on x and y, ``sigma_rad`` on
the heading; seeded) and sends it ``latency_s`` later with its covariance. The runtime's filter
applies each fix at its stamp (its latency compensation), so the latency tests that path.

``clmr sil --mocap HZ`` (``--mocap-latency-ms``, ``--mocap-noise-mm``) runs one beside the demo.
"""

from __future__ import annotations

import heapq
import math
import random
import socket
import threading
import time
from typing import Any

from jetson.runtime.nav.pose_fix_input import pose_fix_datagram

DEFAULT_HZ = 20.0
DEFAULT_LATENCY_S = 0.030
DEFAULT_SIGMA_M = 0.005
DEFAULT_SIGMA_RAD = math.radians(0.3)


class MocapSender:
    """The thread that samples the plant and sends the fixes (:meth:`start`, :meth:`stop`)."""

    def __init__(self, dev: Any, address: tuple[str, int], hz: float = DEFAULT_HZ,
                 latency_s: float = DEFAULT_LATENCY_S, sigma_m: float = DEFAULT_SIGMA_M,
                 sigma_rad: float = DEFAULT_SIGMA_RAD, seed: int = 0):
        if not (0.0 < hz <= 1000.0 and 0.0 <= latency_s <= 5.0 and sigma_m >= 0.0 and sigma_rad >= 0.0):
            raise ValueError(f"mocap: hz {hz:g} (0..1000], latency {latency_s:g} s [0..5], sigmas >= 0")
        self.dev, self.address = dev, address
        self.period, self.latency = 1.0 / hz, latency_s
        self.sigma_m, self.sigma_rad = sigma_m, sigma_rad
        self.rng = random.Random(seed)
        self.sent = 0
        self.problem = ""
        self._stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._thread = threading.Thread(target=self._run, name="sil-mocap", daemon=True)

    def start(self) -> MocapSender:
        self._thread.start()
        return self

    def stop(self) -> dict[str, Any]:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self._sock.close()
        return {"fixes_sent": self.sent, "hz": 1.0 / self.period, "latency_ms": self.latency * 1e3,
                "sigma_mm": self.sigma_m * 1e3, "problem": self.problem}

    def _sample(self) -> tuple[float, bytes] | None:
        """(the Unix time it is due to be sent, the datagram) of one noisy, stamped truth."""
        before = time.time()
        try:
            snap = self.dev.snapshot()
        except Exception as exc:  # noqa: BLE001 - the device stopped: the run is ending
            self.problem = self.problem or f"snapshot failed: {type(exc).__name__}: {exc}"
            return None
        stamp = 0.5 * (before + time.time())
        p = snap.get("plant") or {}
        if not all(k in p for k in ("x", "y", "theta")):
            self.problem = "the plant's snapshot has no pose"
            return None
        g = self.rng.gauss
        sm2, sr2 = self.sigma_m ** 2 or 1e-12, self.sigma_rad ** 2 or 1e-12
        data = pose_fix_datagram(float(p["x"]) + g(0.0, self.sigma_m), float(p["y"]) + g(0.0, self.sigma_m),
                                 float(p["theta"]) + g(0.0, self.sigma_rad), stamp, (sm2, sm2, sr2))
        return stamp + self.latency, data

    def _run(self) -> None:
        due: list[tuple[float, int, bytes]] = []  # (send time, order, datagram)
        next_sample = time.time()
        n = 0
        while not self._stop.is_set():
            now = time.time()
            if now >= next_sample:
                next_sample += self.period
                got = self._sample()
                if got is not None:
                    heapq.heappush(due, (got[0], n, got[1]))
                    n += 1
            while due and due[0][0] <= time.time():
                try:
                    self._sock.sendto(heapq.heappop(due)[2], self.address)
                    self.sent += 1
                except OSError as exc:
                    self.problem = self.problem or f"send failed: {exc}"
            wake = min([next_sample] + [d[0] for d in due[:1]])
            self._stop.wait(max(0.0, wake - time.time()))
