"""``clmr sil`` scheduling: one definition of the priorities (the device's ``[device.scheduling]``,
the loop one above), applied by the device to its own loop."""

from __future__ import annotations

import os

import pytest

from jetson.config import ConfigError
from jetson.runtime.configuration.robot_config import load_robot_config, robot_config
from sim.sil import DEVICE_CPU, SIL_RT_PRIORITY, device_config_for, sil_overrides, sil_priority
from tests.support.scheduling import sched_fifo_allowed


def test_priority_comes_from_the_flag_else_the_file_else_the_sil_default(tmp_path):
    cfg = load_robot_config()
    assert sil_priority(cfg) == SIL_RT_PRIORITY
    assert sil_priority(cfg, 7) == 7 and sil_priority(cfg, 0) == 0
    path = tmp_path / "robot.toml"
    path.write_text("[device.scheduling]\nrealtime_priority = 33\n")
    assert sil_priority(load_robot_config(path)) == 33
    assert sil_priority(load_robot_config(path), 5) == 5
    path.write_text("[device]\nscheduling = 3\n")  # bad input: an error naming the key, not a crash
    with pytest.raises(ConfigError, match="device.scheduling"):
        sil_priority(load_robot_config(path))
    path.write_text("[device.scheduling]\nrealtime_priority = 100\n")
    with pytest.raises(ConfigError, match="device.scheduling.realtime_priority"):
        sil_priority(load_robot_config(path))


def test_the_device_gets_the_priority_and_the_loop_runs_one_above():
    cfg = load_robot_config()
    prio = sil_priority(cfg)
    sched = device_config_for(cfg, realtime_priority=prio).device.scheduling
    assert sched.realtime_priority == SIL_RT_PRIORITY
    assert sched.cpu == (DEVICE_CPU if (os.cpu_count() or 1) > 1 else -1)
    loop = robot_config(cfg.doc, overrides=sil_overrides(prio)).runtime.loop
    assert loop.realtime_priority == SIL_RT_PRIORITY + 1
    off = device_config_for(cfg, realtime_priority=0).device.scheduling
    assert off.realtime_priority == 0 and off.cpu == -1


@pytest.mark.sil
@pytest.mark.timeout(30)
def test_a_launched_device_runs_its_loop_thread_alone_at_the_sil_priority(device_for, sil_config):
    dev = device_for(sil_config())
    problems = dev.snapshot()["scheduling_problems"]  # the loop is serving
    if not sched_fifo_allowed():  # no CAP_SYS_NICE: said, not silently ignored
        assert any("SCHED_FIFO" in p for p in problems)
        return
    assert problems == []  # allowed: it must have been applied
    tids = os.listdir(f"/proc/{dev.pid}/task")
    fifo = [t for t in tids if os.sched_getscheduler(int(t)) == os.SCHED_FIFO]
    assert len(fifo) == 1 < len(tids)  # the loop thread only, not the control thread
    assert os.sched_getparam(int(fifo[0])).sched_priority == SIL_RT_PRIORITY
