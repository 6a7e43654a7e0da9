"""Record a drive for the pose filter's replay test: every Feedback the Mega sent and the plant's true
pose when it was sampled, from the runtime driving the lemniscate on the MuJoCo car (the SIL device's
firmware model and plant on an in-process ``clmr-sim://`` port, on a simulated clock).

    python tests/estimation/record_drive.py   # rewrites tests/estimation/data/mujoco_lemniscate.json.gz

The recording is data, not code under test: tests/estimation/test_pose_replay.py replays it through
the runtime's estimator chain. Regenerate it only on purpose (a protocol or plant change), and say so.
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from jetson.runtime.configuration.robot_config import load_robot_config  # noqa: E402
from jetson.runtime.configuration.settings import DEFAULT_ROBOT_TOML  # noqa: E402
from jetson.runtime.control_loop.clock import Tick  # noqa: E402
from jetson.runtime.control_loop.runner import Runtime  # noqa: E402
from protocol.messages import Feedback  # noqa: E402
from sim.device.device_config import load_device_config  # noqa: E402
from sim.device.sim_url import SimBoard, SimClock  # noqa: E402
from sim.physics.factory import with_engine  # noqa: E402

OUT = Path(__file__).resolve().parent / "data" / "mujoco_lemniscate.json.gz"
RATE_HZ = 100.0
SECONDS = 14.0


class RecordingBoard(SimBoard):
    """A board that keeps each Feedback it sends with the plant's true pose at its sampling."""

    def __init__(self, *args, **kw) -> None:
        self.recorded: list[dict] = []
        super().__init__(*args, **kw)

    def _send(self, msgs: list) -> None:
        for m in msgs:
            if isinstance(m, Feedback):
                p = self.plant.snapshot()
                self.recorded.append({"feedback": dataclasses.asdict(m),
                                      "truth": [p.x, p.y, p.theta, p.v]})
        super()._send(msgs)


def record() -> dict:
    cfg = load_robot_config(overrides={
        "loop": {"rate_hz": RATE_HZ, "telemetry_hz": 0.0, "control_socket": ""},
        "reference": {"source": "trajectory", "trajectory": "lemniscate"}})
    clock = SimClock()
    board = RecordingBoard(with_engine(load_device_config(DEFAULT_ROBOT_TOML), "mujoco"), clock=clock)
    rt = Runtime(cfg, board.url, None, log=lambda m: None, arm=True, clock=clock)
    period_ns = round(1e9 / RATE_HZ)
    for _ in range(round(SECONDS * RATE_HZ)):
        clock.advance(period_ns)
        rt.step(Tick(0, clock(), clock(), 0), clock() * 1e-9)
    return {"what": "clmr run on the lemniscate, MuJoCo car, 100 Hz, simulated clock (record_drive.py)",
            "physics": "mujoco", "rate_hz": RATE_HZ, "samples": board.recorded}


if __name__ == "__main__":
    rec = record()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    with gzip.open(OUT, "wt") as fh:
        json.dump(rec, fh, separators=(",", ":"))
    print(f"{OUT}: {len(rec['samples'])} Feedbacks, {OUT.stat().st_size} bytes")
