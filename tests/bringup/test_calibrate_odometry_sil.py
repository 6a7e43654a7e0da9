"""``clmr calibrate odometry`` on the floor of the MuJoCo car, whose wheel radius, wheelbase, pot centre and
tyres are hidden from the tool (it reads the packaged robot.toml: 33 mm, 0.2 m, the pot's centre at 512).
The operator tapes the distance from the plant's true pose (tests/bringup/conftest.py), the circle's
truth is the plant's own yaw rate, speed and column angle. Targets: the effective rolling radius within
0.2 % of the plant's (its true travel over its wheels' angle: the tape's millimetre) and 1 % of the
geometric one, the steering trim within 0.1 deg (its error is the tool's wheelbase error times the
offset: run ``--distance`` again after ``--circle``), the effective wheelbase within 1 %, the understeer
gradient within 0.0015 rad/(m/s^2) of the one the plant's truth gives (0.1 deg of steering at 1 m/s^2).
One device, the two procedures in order as the docs say, about 20 s of driving."""

from __future__ import annotations

import math
import threading
from dataclasses import replace

import pytest
import tomllib

from jetson.bringup.calibrate_command import main
from jetson.bringup.calibrate_odometry import calibrate_circle, circle_fit
from jetson.dynamics import RobotParams
from jetson.motor import EncodersConfig, MotorsConfig
from sim.device import DeviceConfig
from sim.device.device_config import PhysicsParams
from tests.bringup.conftest import calibrate_args, stand_in, tool_config

pytestmark = [pytest.mark.sil, pytest.mark.timeout(150)]
pytest.importorskip("mujoco")

MOTORS, ENCODERS = MotorsConfig(), EncodersConfig()
TRUE_RADIUS, TRUE_L, TRUE_OFFSET_DEG = 0.0345, 0.21, -1.2  # the wheels point 1.2 deg right of the pot's 512
POT = ENCODERS.steer_sensor
TRUE_CENTRE = POT.center_adc - POT.counts_per_rad * math.radians(TRUE_OFFSET_DEG)
# tyres the tool knows nothing of: less grip, a softer contact, more spin friction than the defaults
TYRES = PhysicsParams(engine="mujoco", sliding=0.9, contact_timeconst_s=0.006, torsional_m=2e-4)
HIDDEN = DeviceConfig(
    robot=RobotParams(L=TRUE_L),
    motors=replace(MOTORS, wheel_radius_m=TRUE_RADIUS),
    encoders=replace(ENCODERS, steer_sensor=replace(POT, center_adc=TRUE_CENTRE)),
).with_device(physics=TYRES)


class Truth(threading.Thread):
    """The plant's state at 50 Hz on the MCU's clock, while the block runs."""

    def __init__(self, dev) -> None:
        super().__init__(daemon=True)
        self.dev, self.rows, self.done = dev, [], threading.Event()

    def run(self) -> None:
        while not self.done.wait(0.02):  # the poll period
            snap = self.dev.snapshot()
            self.rows.append((snap["mcu_time_us"], snap["plant"]))

    def circle(self, mcu_us: tuple[int, int]) -> tuple[float, float, float]:
        """(curvature, a_y, tan(delta)) of the plant over a window, as the tool reads its own: the heading's
        change over the distance travelled (its speed integrated), the mean speed times the mean yaw
        rate, the mean column angle."""
        t0, t1 = (u * 1e-6 for u in mcu_us)
        rows = [(u * 1e-6, p) for u, p in self.rows]
        inside = [(t, p) for t, p in rows if t0 <= t <= t1]
        assert len(inside) > 20, len(inside)
        before = max((r for r in rows if r[0] < t0), key=lambda r: r[0])
        after = min((r for r in rows if r[0] > t1), key=lambda r: r[0])
        pts = [before, *inside, after]

        def at(t: float, key: str) -> float:
            (ta, a), (tb, b) = next((x, y) for x, y in zip(pts, pts[1:], strict=False) if x[0] <= t <= y[0])
            return a[key] + (b[key] - a[key]) * (t - ta) / (tb - ta)

        knots = [(t0, at(t0, "v")), *((t, p["v"]) for t, p in inside), (t1, at(t1, "v"))]
        ds = sum(0.5 * (va + vb) * (tb - ta) for (ta, va), (tb, vb) in zip(knots, knots[1:], strict=False))
        dtheta = at(t1, "theta") - at(t0, "theta")
        delta = sum(p["delta"] for _, p in inside) / len(inside)
        return dtheta / ds, ds * dtheta / (t1 - t0) ** 2, math.tan(delta)


def test_the_distance_then_the_circle_find_the_hidden_radius_trim_and_wheelbase(tmp_path, capsys, quiet):
    with stand_in(HIDDEN) as (dev, op):
        path, _ = tool_config(tmp_path)
        start = dev.snapshot()["plant"]
        args = calibrate_args("odometry", "--distance", "1", "--port", dev.port, "--config", str(path),
                              "--out", str(tmp_path))
        assert main(args, op.operator()) == 0
        end = dev.snapshot()["plant"]
        printed = capsys.readouterr().out
        assert "odometry: counted" in printed and "rolling radius" in printed and "steering trim" in printed
        overlay = tomllib.loads((tmp_path / "calibrate-odometry-distance.toml").read_text())
        radius = overlay["motors"]["wheel_radius_m"]
        effective = TRUE_RADIUS * math.hypot(end["x"] - start["x"], end["y"] - start["y"]) / (
            end["travel"] - start["travel"])  # the true travel over the wheels' angle (a chord: 0.1 %)
        assert radius == pytest.approx(effective, rel=0.002), (radius, effective)
        assert radius == pytest.approx(TRUE_RADIUS, rel=0.01)
        trim_deg = math.degrees((overlay["encoders"]["steer_sensor"]["center_adc"] - TRUE_CENTRE)
                                / POT.counts_per_rad)
        assert abs(trim_deg) < 0.1, trim_deg

        _, cfg = tool_config(tmp_path, overlay)  # merged, as the docs say, before the circle
        truth = Truth(dev)
        truth.start()
        try:
            report = calibrate_circle(dev.port, cfg, op.operator(), log=quiet)
        finally:
            truth.done.set()
            truth.join()
    f = report.findings
    assert f["L"] == pytest.approx(TRUE_L, rel=0.01)
    assert report.overlay == {"robot": {"L": pytest.approx(f["L"], abs=1e-5)}}
    plant = circle_fit([truth.circle(w.mcu_us) for w in f["windows"]])
    assert plant.L == pytest.approx(TRUE_L, rel=0.005)  # the plant's own low-speed wheelbase
    assert f["K"] == pytest.approx(plant.K, abs=0.0015), (f["K"], plant.K)
    print(f"radius {100 * (radius / effective - 1):+.3f} % of the effective, "
          f"{100 * (radius / TRUE_RADIUS - 1):+.3f} % of the geometric; trim {trim_deg:+.3f} deg; "
          f"L {100 * (f['L'] / TRUE_L - 1):+.3f} %; "
          f"K {f['K']:+.5f} (plant {plant.K:+.5f}) rad/(m/s^2); the plant's L "
          f"{100 * (plant.L / TRUE_L - 1):+.3f} %")
