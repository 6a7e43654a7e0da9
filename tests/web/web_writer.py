"""A telemetry writer for the page's tests: firebase-admin, the agreed database layout, real HTTP.

Writes a run the way the forwarder does (``/robots/{robot}/runs/{run}/meta``, batches of samples
under ``.../samples/{key}``, the latest sample plus ``updated_ms`` and ``run`` at ``status``, and
``forwarder`` counters), for a robot following a circle with a decaying tracking error.
"""

from __future__ import annotations

import math
import time
import uuid
from dataclasses import dataclass

import firebase_admin
from firebase_admin import db

from protocol.database import sample_key
from protocol.flags import RunMode, StopReason


def circle_sample(i: int, t: float) -> dict:
    """One sample in the agreed layout: a circle of radius 2 m at 0.5 m/s, error decaying from 0.3 m."""
    radius, v_r = 2.0, 0.5
    omega_r = v_r / radius
    phase = omega_r * t
    err = 0.3 * math.exp(-t / 2.0)
    x_r, y_r = radius * math.cos(phase), radius * math.sin(phase)
    x, y = (radius + err) * math.cos(phase - 0.05 * err), (radius + err) * math.sin(phase - 0.05 * err)
    e_v, e_omega = 0.2 * err, -0.1 * err
    return {
        "i": i, "t": round(t, 4), "x": x, "y": y, "theta": phase + math.pi / 2, "v": v_r - e_v,
        "omega": 0.01 * math.sin(3 * t), "delta": math.atan(0.26 / radius), "x_r": x_r, "y_r": y_r,
        "v_r": v_r, "omega_r": omega_r, "duty_drive": round(0.3 + 0.5 * err, 2),
        "duty_steer": round(0.2 * math.sin(2 * t), 2), "e_v": e_v, "e_omega": e_omega,
        "torque_drive": 0.8 + 2.0 * err, "torque_steer": 0.1 * math.sin(2 * t),
        "k1_v": 50 * (1 + err), "k1_omega": 50 * (1 + 0.5 * err), "k2_v": 10 * (1 + err),
        "k2_omega": 10 * (1 + 0.5 * err), "eps_hat": 0.5 * (1 - math.exp(-t)),
        "period_error_us": 40 * math.sin(7 * t), "compute_us": 300 + 50 * math.sin(5 * t),
        "deadline_misses": 0, "battery_v": 12.4 - 0.01 * t, "status": 0b1_0111_0001, "faults": 0,
        "armed": True, "estop": False, "mode": int(RunMode.ARMED), "reason": int(StopReason.NONE),
    }


@dataclass
class Writer:
    """Writes one run of ``robot`` through an initialised firebase-admin app."""

    app: firebase_admin.App
    robot: str = "clmr-01"
    run: str = ""

    def __post_init__(self) -> None:
        if not self.run:
            self.run = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        self.base = f"robots/{self.robot}"
        self.sent = 0
        self.status_written = 0.0

    def ref(self, path: str) -> db.Reference:
        return db.reference(f"{self.base}/{path}", app=self.app)

    def start(self) -> None:
        self.ref(f"runs/{self.run}/meta").set({"started_ms": int(time.time() * 1000), "robot": self.robot})

    def write(self, samples: list[dict]) -> None:
        """One batch: samples first, then the status and the forwarder counters."""
        self.ref(f"runs/{self.run}/samples").update({sample_key(s["i"]): s for s in samples})
        now = int(time.time() * 1000)
        self.ref("status").set(dict(samples[-1], updated_ms=now, run=self.run))
        self.status_written = time.monotonic()  # when the database had the latest status
        self.sent += len(samples)
        self.ref("forwarder").set({"sent": self.sent, "dropped": 0, "backlog": 0, "updated_ms": now})

    def run_for(self, duration_s: float, rate_hz: float = 50.0, batch: int = 5) -> int:
        """Writes samples in real time for duration_s; returns the number of samples written."""
        self.start()
        t0 = time.monotonic()
        i = 0
        pending = []
        while True:
            t = i / rate_hz
            if t > duration_s:
                break
            delay = t0 + t - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # paces the stream
            pending.append(circle_sample(i, t))
            i += 1
            if len(pending) >= batch:
                self.write(pending)
                pending = []
        if pending:
            self.write(pending)
        return i


def local_app(database_url: str) -> firebase_admin.App:
    """A firebase-admin app for a local database (``http://127.0.0.1:PORT/?ns=NAME``): plain HTTP,
    firebase-admin's local-database credential, no service account."""
    name = f"web-{uuid.uuid4().hex}"
    return firebase_admin.initialize_app(options={"databaseURL": database_url}, name=name)


if __name__ == "__main__":
    import argparse

    p = argparse.ArgumentParser(description="write a test run into a local Realtime Database")
    p.add_argument("--database-url", default="http://127.0.0.1:9000/?ns=clmr")
    p.add_argument("--duration", type=float, default=10.0)
    a = p.parse_args()
    w = Writer(local_app(a.database_url))
    print(w.run, w.run_for(a.duration))
