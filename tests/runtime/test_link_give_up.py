"""A device that dies mid-run (marker ``sil``): the runtime retries for ``[link] give_up_after_s``, then
ends the run with one line and exit 1; the summary counts the outage still going on at the end and
the open attempts that failed (it used to retry for 40 s and report "0 reconnects (longest outage
0 ms)")."""

from __future__ import annotations

import threading
import time

import pytest

from jetson.runtime.configuration.robot_config import load_robot_config, merge_tables
from jetson.runtime.control_loop.runner import Runtime
from jetson.runtime.logs.run_summary import format_summary
from jetson.runtime.run_command import EXIT_ERROR, outcome
from sim.sil import SIL_RT_PRIORITY, launch, sil_overrides
from tests.support.lateness import bare_lateness_s, slack_s
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.sil, pytest.mark.timeout(60)]
GIVE_UP_S = 1.0


def test_a_device_gone_for_good_ends_the_run_after_give_up_after_s_and_is_counted(tmp_path):
    cfg = load_robot_config(overrides=merge_tables(sil_overrides(SIL_RT_PRIORITY),
                                                   {"link": {"give_up_after_s": GIVE_UP_S},
                                                    "loop": {"control_socket": ""}}))
    dev = launch(cfg)
    lines: list[str] = []
    rt = Runtime(cfg, dev.port, tmp_path, log=lines.append, arm=False)
    killed: list[float] = []

    def kill() -> None:
        wait_for(lambda: rt.link.up, 20.0, "the link to come up", period_s=0.02)
        time.sleep(0.5)  # the link up for a while: its poll period a few times over
        killed.append(time.monotonic())
        dev.stop()  # the device and its port gone for good

    threading.Thread(target=kill, daemon=True).start()
    s = rt.run(30.0)
    ended = time.monotonic()
    late = bare_lateness_s()  # this run's bare timer lateness
    assert killed, "the link never came up"
    took = ended - killed[0]
    code, why = outcome(s, rt, 30.0)
    print(f"\nended {took:.2f} s after the kill: {why}; {s['link']['open_failures']} open attempts failed, "
          f"longest outage {s['max_outage_s'] * 1e3:.0f} ms")
    assert code == EXIT_ERROR and "give_up_after_s" in why and rt.gave_up == why
    # the limit, then the dead-link detection (200 ms) and the loop's reaction: within 1.5 s and this
    # run's bare timer lateness
    assert GIVE_UP_S <= took < GIVE_UP_S + slack_s(1.5, lateness_s=late), \
        f"bare timer lateness {late * 1e3:.1f} ms"
    assert s["max_outage_s"] >= GIVE_UP_S - 0.01 and s["link"]["outage_ongoing_s"] >= GIVE_UP_S - 0.01
    assert s["link"]["open_failures"] >= 1 and s["disconnects"] == 1
    assert sum("stopping" in line and "give_up_after_s" in line for line in lines) == 1
    assert "lost at the end:" in format_summary(s)
