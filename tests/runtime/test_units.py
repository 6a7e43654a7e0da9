"""Unit tests of the runtime's pieces: clock, rate table, estimator, supervisor, actuation, UDP input."""

from __future__ import annotations

import json
import math
import socket
import time

import pytest

from jetson.config import ConfigError
from jetson.motor import EncodersConfig, MotorsConfig, drive_encoder, steer_encoder, wrap_int32
from jetson.runtime.configuration.settings import ReferenceConfig, SupervisorConfig
from jetson.runtime.control_loop.actuation import Actuation, steer_limited, to_wire
from jetson.runtime.control_loop.clock import WATCH_STOP_NS, FixedRateClock, now_ns
from jetson.runtime.control_loop.estimator import Estimator
from jetson.runtime.control_loop.rates import rate_table
from jetson.runtime.control_loop.supervisor import LATCHED, RECOVERABLE, Mode, Supervisor, stop_reason
from jetson.runtime.nav.udp_reference import UdpReference, parse_command
from protocol import Feedback, RunMode, Status, StopReason
from tests.support.waiting import wait_for

MOTORS, ENCODERS = MotorsConfig(), EncodersConfig()
DRIVE, STEER = drive_encoder(MOTORS, ENCODERS), steer_encoder(MOTORS, ENCODERS)


# -- clock ---------------------------------------------------------------------------------------

@pytest.mark.timeout(10)
def test_clock_keeps_absolute_deadlines_without_drift():
    clock = FixedRateClock(2_000_000, spin_ns=300_000)  # 500 Hz
    ticks = [clock.wait() for _ in range(100)]
    # consecutive indices, except where a stall made the clock skip deadlines (counted)
    assert all(ticks[i].index == ticks[i - 1].index + 1 + ticks[i].skipped for i in range(1, len(ticks)))
    assert sum(t.skipped for t in ticks) == clock.missed
    assert all(t.deadline_ns == clock.t0_ns + t.index * 2_000_000 for t in ticks)
    assert all(t.wake_ns >= t.deadline_ns for t in ticks)
    # the last deadline is exactly on the grid: late cycles never shift it
    assert ticks[-1].deadline_ns - ticks[0].deadline_ns == (ticks[-1].index - ticks[0].index) * 2_000_000


@pytest.mark.timeout(10)
def test_clock_skips_missed_deadlines_instead_of_bursting():
    clock = FixedRateClock(1_000_000, spin_ns=0)
    clock.wait()
    time.sleep(0.0055)  # a 5.5 ms stall at 1 kHz
    tick = clock.wait()
    assert tick.skipped >= 4
    assert 0 <= tick.period_error_ns < 1_000_000
    nxt = clock.wait()
    assert nxt.index == tick.index + 1 and nxt.skipped == 0


@pytest.mark.timeout(10)
def test_a_warm_up_within_a_sixth_of_the_period_runs_before_every_deadline():
    """A 0.6 ms warm-up at 100 Hz runs before every deadline. A loaded machine can stretch one past
    the sixth, and the clock then rightly leaves the rest out for a second: so the rule is checked
    against each warm-up's measured time, not as a count."""
    clock = FixedRateClock(10_000_000, spin_ns=300_000)  # 100 Hz: a sixth is 1.67 ms
    ran: list = []
    held, left_out = False, 0  # held: a run took over the sixth (its retry is a second away)
    for i in range(20):
        before = len(ran)
        tick = clock.wait(lambda: ran.append(time.sleep(0.0006)))  # 0.6 ms: well within it
        # a wait that woke past its deadline runs none
        assert (len(ran) > before) == (not held and tick.skipped == 0), (i, clock.warm_ns, tick)
        left_out += held
        held = held or (len(ran) > before and clock.warm_ns > clock.period_ns / 6)
    assert ran and clock.warm_skipped == left_out
    assert clock.warm_lead_ns() == (0 if held else min(2 * clock.warm_ns, 1_000_000))


@pytest.mark.unit
def test_a_first_warm_up_leads_by_a_tenth_of_the_period():
    """Before any warm-up has run its duration is unknown: the lead is the most it may be, a tenth of
    the period (with none, a first warm-up of 0.8 ms at 100 Hz woke its cycle 0.6 ms late); after
    one, twice its duration."""
    clock = FixedRateClock(10_000_000, spin_ns=300_000, start_ns=now_ns() - 20_000_000)  # 100 Hz, 2 late
    assert clock.warm_lead_ns() == 1_000_000
    clock.wait(lambda: None)  # past its deadline: skipped to the next, no warm-up
    assert clock.warm_lead_ns() == 1_000_000
    clock.warm_ns, clock._warm_timed = 300_000, True  # as after a 0.3 ms warm-up
    assert clock.warm_lead_ns() == 600_000


@pytest.mark.timeout(10)
def test_a_warm_up_too_long_for_its_lead_is_left_out_and_timed_again_each_second():
    """At 1 kHz a sixth of the period is 167 us: a 0.3 ms warm-up takes the idle time the cycle
    needs. It runs once (and is timed), is then left out (counted, its lead no longer reserved),
    and is tried again a second later."""
    clock = FixedRateClock(1_000_000, spin_ns=300_000)
    runs = []
    ticks = []
    for _ in range(1100):
        ticks.append(clock.wait(lambda: runs.append(clock.index) or time.sleep(0.0003)))
    # the first wait, and once a second after (a third when stalls skipped the index past 2 s)
    assert 2 <= len(runs) <= 1 + (clock.index - runs[0]) // 1000
    assert all(runs[i + 1] - runs[i] >= 1000 for i in range(len(runs) - 1))
    stalled = sum(1 for t in ticks if t.skipped)  # a wait that woke past its deadline runs none
    assert len(runs) + clock.warm_skipped <= len(ticks)
    assert clock.warm_skipped >= len(ticks) - len(runs) - stalled
    assert clock.warm_lead_ns() == 0  # nothing reserved for it before the spin


@pytest.mark.timeout(10)
def test_the_spins_watch_runs_until_its_stop_before_each_deadline_and_never_after():
    """The port is read over and over in the spin (a Feedback arriving then is stamped at once), but
    no read starts within WATCH_STOP_NS of the deadline, and a spin shorter than that has none."""
    clock = FixedRateClock(2_000_000, spin_ns=500_000)  # 500 Hz; the watch has the spin's first 400 us
    calls: list = []
    ticks = [clock.wait(watch=lambda: calls.append((clock.index, now_ns()))) for _ in range(50)]
    deadline = {t.index: t.deadline_ns for t in ticks}
    # stamped inside the call, just after the clock's check: the call itself, or a preemption between
    # them, can make one look late (18-23 us in a slow minute, under Python 3.10: 6 of 50 within 10 us);
    # a watch up to the deadline would put hundreds of calls in the last 50 us of each spin
    late = [(i, deadline[i] - at) for i, at in calls if at >= deadline[i] - WATCH_STOP_NS + 50_000]
    assert len(late) <= 2, f"watches started too near their deadline (index, ns before it): {late[:5]}"
    assert all(at >= deadline[i] - clock.spin_ns for i, at in calls), "a watch ran before the spin"
    watched = {i for i, _ in calls}
    # each wait whose sleep woke in time watches many times (a loaded machine may wake one too late)
    assert len(watched) >= 25 and len(calls) >= 5 * len(watched)
    short = FixedRateClock(2_000_000, spin_ns=WATCH_STOP_NS // 2)
    none: list = []
    for _ in range(10):
        short.wait(watch=lambda: none.append(now_ns()))
    assert none == []


# -- rate table ----------------------------------------------------------------------------------

def test_rate_table_derives_periods_and_telemetry_decimation():
    t = rate_table(200, telemetry_hz=25, watchdog_ms=100, stale_ms=50, dead_ms=200)
    assert t.period_us == 5000 and t.feedback_period_us == 5000
    assert t.telemetry_every == 8 and t.telemetry_hz == pytest.approx(25)


@pytest.mark.parametrize("kwargs, key", [
    ({"watchdog_ms": 2}, "link.watchdog_ms"),
    ({"stale_ms": 1.0}, "supervisor.feedback_stale_ms"),
    ({"dead_ms": 10.0}, "link.dead_after_ms"),
    ({"baud": 115200}, "link.baud"),
])
def test_rate_table_rejects_inconsistent_settings_naming_the_key(kwargs, key):
    base = {"telemetry_hz": 25, "watchdog_ms": 100, "stale_ms": 50, "dead_ms": 200}
    base.update(kwargs)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        rate_table(1000, **base)


def test_rate_table_wire_budget_allows_slow_rates_on_a_slow_link():
    assert rate_table(100, telemetry_hz=25, watchdog_ms=100, stale_ms=50, dead_ms=200, baud=115200)


# -- estimator -----------------------------------------------------------------------------------

def feedback(t_us: int, drive: int, steer: int, status: int = 0, battery_mv: int = 12000) -> Feedback:
    return Feedback(mcu_time_us=t_us % (1 << 32), drive_count=wrap_int32(drive),
                    steer_count=wrap_int32(steer), battery_mv=battery_mv, status=status)


def test_estimator_velocity_uses_mcu_time_and_survives_wraps():
    est = Estimator(DRIVE, STEER, 0.2, window_s=0.01)
    v_true = 0.6
    t0 = (1 << 32) - 35_000  # the MCU clock wraps during the run
    n0 = (1 << 31) - 3000  # and so does the drive counter
    for k in range(60):
        t_us = t0 + k * 5000
        est.update(feedback(t_us, round(n0 + v_true * k * 0.005 * DRIVE.counts_per_unit), 0))
    s = est.state
    assert s.v == pytest.approx(v_true, abs=2 / DRIVE.counts_per_unit / 0.01)
    assert s.x == pytest.approx(v_true * 59 * 0.005, abs=1e-4)
    assert abs(s.y) < 1e-9 and s.t == pytest.approx(59 * 0.005)


def test_estimator_odometry_follows_a_circle_of_eq3():
    L, delta = 0.2, 0.1326
    R = L / math.tan(delta)  # Eq. 2
    est = Estimator(DRIVE, STEER, L, window_s=0.0)
    dt, v = 0.01, 0.6
    steps = round(2 * math.pi * R / (v * dt))
    for k in range(steps + 1):
        est.update(feedback(k * 10_000, round(v * k * dt * DRIVE.counts_per_unit),
                            math.floor(delta * STEER.counts_per_unit)))
    s = est.state
    assert math.hypot(s.x, s.y) < 0.05  # about back at the start after one lap
    assert s.delta == pytest.approx(delta, abs=1 / STEER.counts_per_unit)
    # exactly the arc of Eq. 2-3 that the quantised counts describe: radius from the counted
    # steering angle, length from the counted travel
    r_q = L / math.tan(s.delta)
    theta = DRIVE.position(round(v * steps * dt * DRIVE.counts_per_unit)) / r_q
    assert s.theta == pytest.approx(theta, rel=1e-9)
    assert math.hypot(s.x - r_q * math.sin(theta), s.y - r_q * (1 - math.cos(theta))) < 1e-4


def test_estimator_ignores_repeated_sample():
    est = Estimator(DRIVE, STEER, 0.2)
    est.update(feedback(1000, 0, 0))
    a = est.update(feedback(11000, 100, 0))
    b = est.update(feedback(11000, 100, 0))
    assert a is b


# -- supervisor ----------------------------------------------------------------------------------

def state(**kw):
    est = Estimator(DRIVE, STEER, 0.2)
    s = est.update(feedback(0, 0, 0, status=kw.pop("status", 0)))
    from dataclasses import replace
    return replace(s, **kw)


def arm(sup: Supervisor) -> None:
    sup.request_arm()
    for k in range(sup.cfg.arm_zero_cycles + 2):
        sup.assess(0.01 * k, True, 1000, state(samples=k + 1))


def test_supervisor_arms_only_after_zero_cycles_with_fresh_feedback():
    sup = Supervisor(SupervisorConfig(arm_zero_cycles=3), 50_000, 0.87)
    assert sup.assess(0, False, math.inf, None) is Mode.DISCONNECTED
    # connected, no arm request: IDLE, however long
    assert all(sup.assess(0.01 * k, True, 1000, state(samples=k + 1)) is Mode.IDLE for k in range(500))
    assert sup.reason == "awaiting_arm"
    sup.request_arm()
    modes = [sup.assess(5 + 0.01 * k, True, 1000, state(samples=600 + k)) for k in range(4)]
    assert modes[:3] == [Mode.STARTING] * 3 and modes[3] is Mode.ARMED
    # a stale sample (same sample count) does not count towards arming
    sup2 = Supervisor(SupervisorConfig(arm_zero_cycles=3), 50_000, 0.87)
    sup2.request_arm()
    for k in range(10):
        assert sup2.assess(0.01 * k, True, 1000, state(samples=1)) is not Mode.ARMED or k >= 3
    assert sup2.mode is Mode.STARTING


@pytest.mark.parametrize("change, reason, mode", [
    ({"v": 5.0}, "speed_limit", Mode.TRIPPED),
    ({"delta": 1.2}, "steer_limit", Mode.TRIPPED),
    ({"x": math.nan}, "nonfinite", Mode.TRIPPED),
    ({"status": int(Status.ESTOP)}, "estop", Mode.ESTOP),
    ({"status": int(Status.WATCHDOG_TRIPPED | Status.ARMED)}, "mcu_watchdog", Mode.STARTING),
])
def test_supervisor_trips_with_a_reason(change, reason, mode):
    sup = Supervisor(SupervisorConfig(), 50_000, 0.87)
    arm(sup)
    assert sup.armed
    assert sup.assess(1.0, True, 1000, state(samples=100, **change), mcu_acked=True) is mode
    assert sup.reason == reason and sup.trips == {reason: 1}


def test_supervisor_reads_mcu_status_only_once_it_acknowledged_the_arming():
    sup = Supervisor(SupervisorConfig(), 50_000, 0.87)
    arm(sup)
    stale_status = int(Status.WATCHDOG_TRIPPED)  # the feedback still predates our ENABLE command
    for k in range(5):
        assert sup.assess(1 + k * 0.01, True, 1000, state(samples=100 + k, status=stale_status)) is Mode.ARMED
    armed_status = int(Status.ARMED)
    assert sup.assess(1.1, True, 1000, state(samples=110, status=armed_status), mcu_acked=True) is Mode.ARMED
    # never acknowledged: the commands are not getting through
    modes = [sup.assess(2 + k * 0.01, True, 1000, state(samples=200 + k)) for k in range(21)]
    assert modes[:20] == [Mode.ARMED] * 20  # ARM_CONFIRM_CYCLES of patience
    assert modes[20] is Mode.STARTING and sup.reason == "mcu_not_armed"


def test_supervisor_stale_feedback_disarms_and_rearms_through_starting():
    sup = Supervisor(SupervisorConfig(arm_zero_cycles=2), 50_000, 0.87)
    arm(sup)
    assert sup.assess(1.0, True, 80_000, state(samples=50, status=int(Status.ARMED))) is Mode.STARTING
    assert sup.reason == "stale_feedback"
    assert sup.assess(1.01, True, 1000, state(samples=51)) is Mode.STARTING
    assert sup.assess(1.02, True, 1000, state(samples=52)) is Mode.ARMED


def test_supervisor_latched_trip_stays_until_an_arm_request_finds_the_limit_clear():
    sup = Supervisor(SupervisorConfig(arm_zero_cycles=1), 50_000, 0.87)
    arm(sup)
    sup.trip("nonfinite", 1.0)
    for k in range(20):
        assert sup.assess(1 + k * 0.01, True, 1000, state(samples=200 + k)) is Mode.TRIPPED
    sup.request_arm()  # still over the limit: refused, the reason says why
    assert sup.assess(1.3, True, 1000, state(samples=230, v=5.0)) is Mode.TRIPPED
    assert sup.reason == "speed_limit" and not sup.granted
    sup.request_arm()
    assert sup.assess(1.4, True, 1000, state(samples=231)) is Mode.STARTING
    assert sup.assess(1.5, True, 1000, state(samples=232)) is Mode.ARMED


def test_supervisor_estop_holds_until_a_reset_the_mcu_answers_and_a_new_arm_request():
    sup = Supervisor(SupervisorConfig(arm_zero_cycles=1), 50_000, 0.87)
    arm(sup)
    assert sup.assess(1.0, True, 1000, state(samples=60), estop_request=True) is Mode.ESTOP
    assert not sup.granted
    # released: still ESTOP, with or without the MCU's latch, however long
    for k in range(500):
        assert sup.assess(1.1 + k * 0.01, True, 1000, state(samples=61 + k)) is Mode.ESTOP
    assert not sup.resetting
    latched = int(Status.ESTOP)
    sup.request_arm()  # refused: an arm never resets
    assert sup.assess(6.5, True, 1000, state(samples=590, status=latched)) is Mode.ESTOP
    assert not sup.resetting and not sup.arm_pending
    sup.request_reset("terminal")
    assert sup.assess(7.0, True, 1000, state(samples=600, status=latched)) is Mode.ESTOP and sup.resetting
    # feedback that predates the RESET says nothing; the answer to it (ESTOP clear) ends the reset
    assert sup.assess(7.01, True, 1000, state(samples=601, status=latched)) is Mode.ESTOP
    assert sup.assess(7.02, True, 1000, state(samples=602), reset_acked=True) is Mode.IDLE
    assert sup.reason == "reset" and not sup.granted and sup.resets[-1].mode == "done"
    for k in range(100):  # disarmed until a new arm request
        assert sup.assess(7.03 + 0.01 * k, True, 1000, state(samples=603 + k)) is Mode.IDLE
    sup.request_arm()
    assert sup.assess(8.1, True, 1000, state(samples=710)) is Mode.STARTING
    assert sup.assess(8.11, True, 1000, state(samples=711)) is Mode.ARMED


def test_supervisor_reset_refused_while_the_mcu_keeps_its_estop():
    sup = Supervisor(SupervisorConfig(arm_zero_cycles=1), 50_000, 0.87)
    latched = int(Status.ESTOP | Status.ESTOP_INPUT)
    assert sup.assess(0.0, True, 1000, state(samples=1, status=latched)) is Mode.ESTOP
    sup.request_reset()
    for k in range(10):
        assert sup.assess(0.01 * k, True, 1000, state(samples=2 + k, status=latched), reset_acked=True) \
            is Mode.ESTOP
    assert not sup.resetting and not sup.granted
    assert sup.resets[-1].mode == "refused" and "input is open" in sup.resets[-1].reason


def test_supervisor_recoverable_stops_keep_the_grant_estops_and_disarm_withdraw_it():
    sup = Supervisor(SupervisorConfig(arm_zero_cycles=1), 50_000, 0.87)
    arm(sup)
    assert sup.assess(1.0, False, math.inf, None) is Mode.DISCONNECTED and sup.granted
    assert sup.assess(1.1, True, 1000, state(samples=70)) is Mode.STARTING  # re-arms through STARTING
    assert sup.assess(1.2, True, 1000, state(samples=71)) is Mode.ARMED
    sup.request_disarm()
    assert sup.assess(1.3, True, 1000, state(samples=72)) is Mode.IDLE and sup.reason == "operator"
    assert sup.assess(1.4, False, math.inf, None) is Mode.DISCONNECTED
    assert sup.assess(1.5, True, 1000, state(samples=73)) is Mode.IDLE  # no grant: no re-arm


@pytest.mark.parametrize("cfg, battery_mv, reason", [
    (SupervisorConfig(battery_sense_wired=True), 0, "battery_sense"),
    (SupervisorConfig(min_battery_v=10.5), 9800, "low_battery"),
])
def test_supervisor_refuses_to_arm_on_a_battery_it_cannot_trust(cfg, battery_mv, reason):
    sup = Supervisor(cfg, 50_000, 0.87)
    sup.request_arm()
    s = state(samples=1, battery_v=battery_mv * 1e-3)
    assert sup.assess(0.0, True, 1000, s) is Mode.IDLE and sup.reason == reason and not sup.granted
    assert stop_reason(reason) is StopReason[reason.upper()]
    sup.request_arm()  # a good reading: armed
    assert sup.assess(0.1, True, 1000, state(samples=2, battery_v=12.0)) is Mode.STARTING


def test_every_supervisor_mode_and_stop_reason_has_its_wire_code():
    assert {m.run_mode.name for m in Mode} == set(RunMode.__members__)
    stops = RECOVERABLE | LATCHED | {"estop", "awaiting_arm", "no_reference", "operator", "not_connected",
                                     "outage", "reset"}
    for reason in stops:
        assert stop_reason(reason) is not StopReason.NONE, reason
    assert stop_reason("armed") is StopReason.NONE


# -- actuation -----------------------------------------------------------------------------------

def test_inverse_model_round_trips_through_the_forward_model():
    act = Actuation(MOTORS, math.radians(45), 12.0)
    d = act.duties(8.0, 0.05, 0.6, 0.0, 0.1, 11.5)
    assert not d.saturated
    assert act.drive.force(d.drive, 0.6, 11.5) == pytest.approx(8.0, rel=1e-6)
    assert act.steer.force(d.steer, 0.0, 11.5) == pytest.approx(0.05, rel=1e-6)


def test_actuation_saturates_and_never_pushes_past_the_steering_limit():
    act = Actuation(MOTORS, math.radians(45), 12.0)
    d = act.duties(1e6, 1.0, 0.0, 0.0, math.radians(46), 12.0)
    assert d.saturated and abs(d.drive) <= 1.0 and d.steer == 0.0 and d.torque_steer == 0.0
    assert steer_limited(-1.0, math.radians(46), math.radians(45)) == -1.0
    assert act.duties(math.nan, 0.0, 0.0, 0.0, 0.0, 12.0).drive == 0.0
    assert to_wire(1.5) == 10000 and to_wire(-0.25) == -2500 and to_wire(math.inf) == 0
    # no battery reading: the nominal voltage is used
    assert act.duties(5.0, 0.0, 0.0, 0.0, 0.0, 0.0).drive == act.duties(5.0, 0.0, 0.0, 0.0, 0.0, 12.0).drive


# -- UDP reference -------------------------------------------------------------------------------

def test_parse_command_forms():
    assert parse_command(b'{"v": 0.5, "delta": 0.1}', 0.2).delta == 0.1
    assert parse_command(b'{"v": 0.5, "omega": 0.2}', 0.2).omega == 0.2
    c = parse_command(b'{"linear": {"x": 0.6}, "angular": {"z": 0.4}}', 0.2)
    assert c.delta == pytest.approx(math.atan(0.2 * 0.4 / 0.6))  # Eq. 3
    assert parse_command(b'{"stop": true}', 0.2).stop
    for key in ("arm", "disarm", "estop"):  # the operator's requests: never a motion
        c = parse_command(json.dumps({key: True, "v": 1.0, "delta": 0.1}).encode(), 0.2)
        assert c.request == key and c.stop and c.v == 0.0
    for bad in (b"garbage", b"[1, 2]", b'{"v": NaN, "delta": 0}', b'{"v": 0.5}', b'{"v": "fast", "delta": 0}',
                b"\xff\xfe"):
        with pytest.raises(ValueError):
            parse_command(bad, 0.2)


@pytest.mark.timeout(10)
def test_udp_reference_counts_rejections_keeps_the_last_good_and_times_out():
    ref = UdpReference(ReferenceConfig(udp_port=0, udp_timeout_s=0.05), 0.2, math.radians(45))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.sendto(json.dumps({"v": 3.0, "omega": 0.2}).encode(), ref.address)
        tx.sendto(b"not json", ref.address)
        t = now_ns()
        # polled until both are read (loopback may deliver them after sendto returns; a poll reads
        # within a time budget, the rest waits for the next cycle's poll)
        wait_for(lambda: ref.poll(t) or ref.accepted + ref.rejected >= 2, 2.0, "both datagrams read")
        assert ref.accepted == 1 and ref.rejected == 1
        v, omega, why = ref.reference(t, 0.0)
        assert (v, omega, why) == (3.0, 0.2, "")  # the runtime clamps it; the garbage lost nothing
        assert ref.reference(t + 60_000_000, 0.0) == (0.0, 0.0, "udp_timeout")
        assert ref.timeouts == 1
    finally:
        tx.close()
        ref.close()


# -- reference clock -----------------------------------------------------------------------------

def test_rewind_matches_the_trajectory_sampled_earlier():
    from jetson.reference import make_trajectory
    from jetson.runtime.control_loop.reference_clock import rewind

    for name in ("circle", "lemniscate"):
        traj = make_trajectory(name)
        for t, a in ((3.0, 0.01), (7.2, 0.05)):
            approx, exact = rewind(traj.sample(t), a), traj.sample(t - a)
            assert math.hypot(approx.x - exact.x, approx.y - exact.y) < 2e-4 * (a / 0.05) ** 2 + 1e-7
            assert approx.v == pytest.approx(exact.v, abs=1e-3)


def test_reference_clock_runs_through_short_stops_and_pauses_long_ones():
    from jetson.reference import make_trajectory
    from jetson.runtime.control_loop.reference_clock import ReferenceClock, nearest_time

    rc = ReferenceClock(pause_after_s=0.3)
    rc.advance(1.0, armed=False)
    assert rc.t == 0.0  # not started before the first arm
    assert rc.arm() is True
    for _ in range(100):
        rc.advance(0.01, armed=True)
    for _ in range(20):  # a 0.2 s stop: the reference runs on
        rc.advance(0.01, armed=False)
    assert rc.t == pytest.approx(1.2) and rc.arm() is False
    for _ in range(100):  # a 1 s stop: paused after 0.3 s
        rc.advance(0.01, armed=False)
    assert rc.paused and rc.t == pytest.approx(1.5, abs=0.011)
    assert rc.arm() is True and rc.resyncs == 1
    circle = make_trajectory("circle")
    p = circle.sample(4.0)
    assert nearest_time(circle, p.x, p.y, 1.5) == pytest.approx(4.0, abs=0.003)
    lap = 2 * math.pi / 0.4  # the circle passes the start again every lap: never skip a lap
    assert nearest_time(circle, 0.0, 0.0, 0.2) == pytest.approx(0.0, abs=0.003)
    assert nearest_time(circle, 0.0, 0.0, lap - 0.3) == pytest.approx(lap, abs=0.003)


# -- telemetry -----------------------------------------------------------------------------------

def test_telemetry_carries_the_commands_duties_in_whole_percent():
    """TelemetryState's duty_drive, duty_steer: the record's duty (the cycle's Command) x 100,
    rounded, saturated to +-100; a non-finite one 0 (protocol v5)."""
    from jetson.runtime.control_loop.cycle import (
        COLUMNS,
        CycleRecord,
        duty_percent,
        telemetry_frames,
        wire_safe,
    )
    from protocol import TelemetryState, decode_frame, encode

    got = [duty_percent(d) for d in (0.25, -0.1237, 0.996, 1.7, -3.0, 0.004, math.nan, -math.inf)]
    assert got == [25, -12, 100, 100, -100, 0, 0, 0]
    # half a percent is rounded away from zero from the Command's whole units, whatever the float
    assert [duty_percent(n * 1e-4) for n in (-450, 450, -350, 250, -149)] == [-5, 5, -4, 3, -1]
    assert duty_percent(-0.045) == duty_percent(-450 * 1e-4) == -5  # the CSV's digits and the record's
    rec = CycleRecord(**dict.fromkeys(COLUMNS, 0))._replace(duty_drive=0.3749, duty_steer=-1.2, x=1.5)
    state, _ = telemetry_frames(wire_safe(rec, [0.0] * len(COLUMNS)), 0, 3, 0)
    assert (state.duty_drive, state.duty_steer) == (37, -100)
    back = decode_frame(encode(state))
    assert isinstance(back, TelemetryState) and (back.duty_drive, back.duty_steer, back.x) == (37, -100, 1.5)
