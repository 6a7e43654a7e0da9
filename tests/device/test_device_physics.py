"""The device's plant: given or chosen by engine (``--physics`` everywhere), stepped continuously, and
its Feedbacks' lateness on the device's own clock (``sim/device/feedback_timing.py``)."""

from __future__ import annotations

import argparse
import math
import statistics
import time

import pytest

from jetson.config import ConfigError
from sim.device import Device, DeviceConfig, start_device
from sim.device.actuated_robot import Plant
from sim.device.device_command import build_config, configure
from sim.device.feedback_timing import LATE_AFTER_S, FeedbackTiming
from sim.physics.factory import with_engine
from tests.support.lateness import bare_lateness_s, slack_s


def test_feedback_timing_counts_late_ones_and_its_percentiles():
    ft = FeedbackTiming()
    assert ft.as_dict()["p50_us"] is None and ft.as_dict()["late_share"] == 0.0
    for lateness in (1e-5, 2e-4, 6e-4, 1.2e-3, 0.05):
        ft.add(lateness)
    d = ft.as_dict()
    assert LATE_AFTER_S == 1e-3 and d["late_after_us"] == 1000.0
    assert (d["feedbacks"], d["late"], d["late_share"]) == (5, 2, 0.4)
    assert d["late_share_500us"] == pytest.approx(0.6) and ft.share_after(0.03) == pytest.approx(0.2)
    assert d["p50_us"] == pytest.approx(600.0) and d["max_us"] == pytest.approx(50000.0)
    assert d["p99_us"] == pytest.approx(50000.0)  # beyond the histogram: the maximum itself


def test_the_plant_is_the_one_given_or_the_engines():
    mine = Plant(DeviceConfig())
    dev = Device(DeviceConfig(), plant=mine)
    try:
        assert dev.plant is mine and dev.call(lambda now: dev.physics) == "Plant"
    finally:
        dev.stop()
    dev = Device(DeviceConfig())
    try:
        assert type(dev.plant) is Plant and dev.physics == "model"
    finally:
        dev.stop()
    with pytest.raises(ConfigError, match="--physics 'bullet'"):
        with_engine(DeviceConfig(), "bullet")
    assert with_engine(DeviceConfig(), None) == DeviceConfig()


def test_clmr_device_physics_option_overrides_the_config():
    p = argparse.ArgumentParser()
    configure(p)
    assert build_config(p.parse_args([])).device.physics.engine == "model"
    assert build_config(p.parse_args(["--physics", "mujoco"])).device.physics.engine == "mujoco"
    with pytest.raises(SystemExit):
        p.parse_args(["--physics", "bullet"])


def test_a_missing_engine_package_is_one_config_error(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "mujoco" else real(name, *a))
    with pytest.raises(ConfigError, match=r"pip install -e '\.\[physics\]'"):
        start_device(DeviceConfig(), physics="mujoco", process=False)


class RecordingPlant(Plant):
    """The model plant, recording how far behind the device's clock each Feedback's sampling found it."""

    def __init__(self, cfg: DeviceConfig) -> None:
        super().__init__(cfg)
        self.lags: list[float] = []
        self.behind = 0.0

    def advance(self, t: float, out) -> None:
        self.behind = t - self.t
        super().advance(t, out)

    def sensors(self):
        self.lags.append(self.behind)  # the device advances to the Feedback's time, then reads
        return super().sensors()


def test_the_device_steps_the_plant_between_events():
    """No host: the only events are the boot schedule's Feedbacks (10 ms apart). Stepped only at
    events, each Feedback would find the plant 10 ms behind; stepped continuously, about one 1 ms step."""
    cfg = DeviceConfig()
    plant = RecordingPlant(cfg)
    dev = Device(cfg, plant=plant).start()
    try:
        time.sleep(0.4)  # the window the lags are sampled over
        lags = list(plant.lags)
        late = bare_lateness_s()  # this run's bare timer lateness, the device running
    finally:
        dev.stop()
    assert dev.error is None and len(lags) >= 10
    # about a step (a loaded machine's late wake-ups on top), far from the 10 ms of stepping at events only
    assert statistics.median(lags) <= slack_s(3 * cfg.device.plant.dt_s, wakeups=1, lateness_s=late), \
        (f"bare timer lateness {late * 1e3:.1f} ms", lags)


@pytest.mark.sil
@pytest.mark.timeout(60)
def test_a_device_process_gets_the_engine_through_its_config():
    pytest.importorskip("mujoco")
    with start_device(DeviceConfig(), physics="mujoco") as dev:
        snap = dev.snapshot()
    assert snap["physics"] == "mujoco" and math.isfinite(snap["plant"]["x"])
