"""The fixed-rate closed loop: link -> estimator -> supervisor -> reference -> controller -> duty.

One cycle, at absolute deadline ``k`` (:mod:`jetson.runtime.control_loop.clock`):

1. read every frame that arrived (:class:`~jetson.runtime.mcu_link.link.Link`), update the estimate;
2. the supervisor decides whether the motors may move (else zero duty, ENABLE cleared);
3. armed: sample the reference at the run's reference time (it advances only while armed, so a
   stop pauses the trajectory), correct it from the measured pose in ``tracking`` mode, run the
   controller of :mod:`jetson.control` unchanged (Eq. 57), turn its torques into duties with
   the inverse motor model (:mod:`jetson.runtime.control_loop.actuation`);
4. send the COMMAND (and, decimated, the telemetry frames), measure, log.

The controller is reset at every (re-)arm: its integrals (Eq. 24) and adapted gains restart.

Arming is the operator's (:class:`~jetson.runtime.control_loop.supervisor.Supervisor`), and every request goes
through :class:`~jetson.runtime.control_loop.arming.Arming`, which knows its source: ``Runtime(arm=True)`` is
an arm request at the first connection (``clmr run --arm``; an e-stop found latched there is never
reset: the run waits for ``r``, or ends with exit 4 when it has a duration);
:meth:`Runtime.operator` takes the terminal's keys (``arm``, ``disarm``, ``estop``, ``reset``),
:meth:`Runtime.submit` any source's (the navigation input's, the control socket's of ``clmr reset``).
A reset is its own act and never arms: RESET (no ENABLE) until the MCU's feedback shows its latch
cleared; then the robot waits, disarmed, for a new arm request.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from jetson.config import ConfigError
from jetson.estimation.imu import ImuReader, ImuSample
from jetson.estimation.traction import SlideWatch
from jetson.realtime import realtime
from jetson.reference import RefSample, track
from jetson.reference.launch import RisingSpeedLimit, ramp_time
from jetson.runtime.configuration.robot_config import RobotConfig
from jetson.runtime.control_loop.arming import KINDS, Request, Source
from jetson.runtime.control_loop.assembly import assemble, open_control
from jetson.runtime.control_loop.clock import FixedRateClock, Tick, now_ns
from jetson.runtime.control_loop.cycle import COLUMNS, CycleRecord
from jetson.runtime.control_loop.cycle_records import Control, Timing, cycle_record
from jetson.runtime.control_loop.estimator import HOME_BEFORE_ARM, State, predict
from jetson.runtime.control_loop.pose_fusion import PoseFusion
from jetson.runtime.control_loop.rates import RateTable
from jetson.runtime.control_loop.reference_clock import clamped, nearest_time, rewind
from jetson.runtime.control_loop.sinks import CsvSink, CycleSink, NavSink, TelemetrySink
from jetson.runtime.control_loop.supervisor import Mode, stop_reason
from jetson.runtime.logs.cyclelog import CycleLog
from jetson.runtime.logs.log_process import LogProcess, run_log
from jetson.runtime.logs.run_folder import RunFolder, write_summary
from jetson.runtime.logs.run_summary import RunStats, plot_run, summarise
from jetson.runtime.nav.nav_input import BoundedLog
from jetson.runtime.nav.nav_status import NavStatus
from jetson.runtime.nav.pose_fix_input import PoseFixUdp
from protocol import (
    Command,
    CommandFlags,
    Fault,
    FaultCode,
    Feedback,
    Log,
    Status,
    encode,
)

STOP_FRAMES = 3  # zero commands sent when the run ends
PROGRESS_EVERY_S = 0.5
OPERATOR_LOG_EVERY_S = 1.0  # at most one "operator: <request>" line per request per this long
PHASE_LOCK_AFTER = 10  # samples of the MCU clock sync before the phase lock acts
PHASE_LOCK_GAIN = 0.2  # share of the phase error removed per cycle (within 1/20 period)
HOME_WAIT_SAMPLES = 2 * HOME_BEFORE_ARM  # --arm waits at most this many feedback samples for the homing
# flag bits as plain ints: an IntFlag & costs microseconds, run several times per cycle (hot path)
ENABLE, RESET, ESTOP, BRAKE = (int(f) for f in (CommandFlags.ENABLE, CommandFlags.RESET, CommandFlags.ESTOP,
                                                 CommandFlags.BRAKE))
WATCHDOG_TRIPPED = int(Status.WATCHDOG_TRIPPED)


@contextmanager
def no_gc_pauses() -> Iterator[None]:
    """No cyclic-GC pass inside the loop (one can take 100 ms in a big process): the objects that
    exist are frozen out of collection, automatic collection is off; both restored afterwards.
    The loop's own objects are freed by reference counting."""
    gc.collect()
    gc.freeze()
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if enabled:
            gc.enable()


class Step(NamedTuple):
    """What one cycle did (:meth:`Runtime.step`): its run time, the supervisor's mode, its record."""

    t: float
    mode: Mode
    record: CycleRecord


@dataclass
class Progress:
    t: float
    t_ref: float
    mode: str
    reason: str
    ex: float
    ey: float
    link_up: bool


@dataclass
class Runtime:
    cfg: RobotConfig
    port: str
    out_dir: Path | None = None
    log: Callable[[str], None] = print
    arm: bool = False  # an operator's arm request at start (clmr run --arm); False: wait for one
    home_before_arm: bool = False  # that request waits for HOME_BEFORE_ARM pot readings at rest (clmr sil)
    # host ns of the link's stamps and the cycle's compute time; run() paces on the monotonic clock,
    # another clock (a test's, with an in-process port: sim/device/sim_url.py) is for step() alone
    clock: Callable[[], int] = now_ns
    rates: RateTable = field(init=False)

    def __post_init__(self) -> None:
        p = open_control(assemble(self.cfg, self.port, self.log, self.clock), self.cfg, self.port, self.log)
        self.rates, self.link, self.estimator, self.mcu_clock = p.rates, p.link, p.estimator, p.mcu_clock
        self.supervisor, self.controller, self.actuation = p.supervisor, p.controller, p.actuation
        self.trajectory, self.udp, self.ref_clock = p.trajectory, p.udp, p.ref_clock
        self.nav = p.nav  # the navigation input (UDP or the ROS node's), polled every cycle
        self.nav_speed = RisingSpeedLimit(self.cfg.runtime.reference.max_accel)  # its speed's rise
        self.control = p.control  # the local control socket of clmr reset (None: off)
        self.arming = p.arming  # who may stop, reset and arm; the flags of each Command
        self.traction = p.traction  # the drive-force limit, wheelspin and the traction trip
        self.slide = SlideWatch(self.cfg.runtime.traction, self.cfg.robot.L)  # the gyro against Eq. 3
        self.predictor = p.predictor  # the commands in flight; the pose they lead to ([controller] predictor)
        self._drive_force = 0.0  # the drive force of the last committed control (N)
        self.imu = ImuReader(self.cfg.runtime.imu)  # the Mega's IMU ([imu]; Feedback v4), if any
        self._imu: ImuSample | None = None  # the latest feedback's reading
        self._imu_sample = -1
        pf = self.cfg.runtime.pose_filter
        self.pose = PoseFusion(pf, self.cfg.robot.L)  # the fused pose: odometry, gyro, pose fixes
        self.pose_fixes: PoseFixUdp | None = None  # [pose_filter] fix_udp_port's input (None: off)
        if pf.enabled and pf.fix_udp_port:
            try:
                self.pose_fixes = PoseFixUdp(pf.fix_udp_bind, pf.fix_udp_port, pf.fix_sigma_m,
                                             math.radians(pf.fix_sigma_deg), self.log)
            except OSError as exc:
                raise ConfigError(f"pose_filter.fix_udp_port = {pf.fix_udp_port}: cannot listen on "
                                  f"{pf.fix_udp_bind}: {exc.strerror or exc}") from None
        self._nav_why = ""  # why the navigation reference is a stop ('' when live)
        self._stop_flags = p.stop_flags
        self._arm_at_connect = self.arm  # --arm: a request at the first connection, never a reset
        self._start_wait = -1  # --arm's request held while the steering zero homes at rest (samples waited)
        # the supervisor's request drops when --arm was given: any since (a stop, a link loss, a reset)
        # drops --arm's request too, before the first connection or while it waits for the robot at rest
        self._start_drops = self.supervisor.dropped
        self._start_seen = -1
        self.start_refused = ""  # why --arm was not acted on at the first connection
        self._t = 0.0  # the current cycle's run time (requests are stamped with it)
        self.stats = RunStats()
        self.watchdog_trips = 0
        self.fault_events: dict[str, int] = {}
        self._last_watchdog = False
        self._was_up = False
        self._operator_lines = BoundedLog(OPERATOR_LOG_EVERY_S)
        self._ex = self._ey = math.nan
        self._armed_prev = False
        self._reported_mcu = False
        self.first_grant_t: float | None = None  # run time of the first granted arm request
        self.ended_by = ""  # a latched trip that ended a run with a duration
        self.gave_up = ""  # why the run ended on a link lost too long ([link] give_up_after_s)
        self.interrupted = False
        self._held: Control | None = None  # the last command, held while no new feedback arrives
        self._controlled_sample = -1
        self._last_input: tuple[State, int, float] | None = None  # of the last control, for _warm
        self._prev_deadline: int | None = None
        self._loop_clock: FixedRateClock | None = None  # run()'s (its warm-ups left out: the summary)
        self._cyclelog: CycleLog | None = None
        self._mcaplog: LogProcess | None = None  # run.mcap beside cycles.csv, written by its own process
        self._folder: RunFolder | None = None
        self.log_problems: list[str] = []  # the run logs' failures (a full disk), one line each
        self._state: State | None = None  # this cycle's estimate (None: the link is down)
        self._t0_ns: int | None = None  # step()'s run time origin (run(): the fixed-rate clock's)
        # the per-cycle outputs: telemetry, navigation; a run with a folder adds its logs (open_logs)
        self.telemetry = TelemetrySink(self.link, self.rates.telemetry_every, lambda: self._state is not None,
                                       lambda: int(stop_reason(self.supervisor.reason)))
        self.sinks: list[CycleSink] = [self.telemetry, NavSink(lambda: self.nav, self._nav_status)]
        self.summary: dict[str, Any] = {}

    @property
    def has_reference(self) -> bool:
        return self.supervisor.has_reference

    @property
    def t(self) -> float:
        """The run time (s) of the current cycle, the last one stepped (requests are stamped with it)."""
        return self._t

    def reference(self, s: State, now: int, age_s: float = 0.0) -> RefSample:
        """The controller's reference for estimate ``s`` at host ns ``now`` (sampled, then clamped)."""
        return self._reference(s, now, age_s)[1]

    def summary_at(self, t: float) -> dict[str, Any]:
        """The summary :meth:`run` would return at run time ``t`` (not written to the run folder)."""
        return self._summary(t, write=False)

    def submit(self, requests: list[Request]) -> Request | None:
        """One batch of operator requests (any sources): the winner acts if it may (stop wins)."""
        for r in requests:
            self._operator_line(f"{r.kind}/{r.source.value}", f"runtime: {r.source.value}: {r.kind}"
                                + (f" ({r.detail})" if r.detail else ""))
        return self.arming.submit(requests, self._t, self.link.up)

    def request_estop(self) -> None:
        """The terminal's e-stop: Commands carry ESTOP (the MCU latches it) until a reset."""
        self.submit([Request("estop", Source.TERMINAL)])

    def request_arm(self) -> None:
        """The terminal's arm request (refused while an e-stop is latched: reset first)."""
        self.submit([Request("arm", Source.TERMINAL)])

    def request_disarm(self) -> None:
        """The terminal's disarm: zero commands (stop mode) until the next arm request."""
        self.submit([Request("disarm", Source.TERMINAL)])

    def request_reset(self) -> None:
        """The terminal's reset of a latched e-stop (never arms)."""
        self.submit([Request("reset", Source.TERMINAL)])

    def operator(self, request: str) -> None:
        """One terminal request by name: ``arm``, ``disarm``, ``estop`` or ``reset`` ('' or unknown: none)."""
        if request in KINDS:
            self.submit([Request(request, Source.TERMINAL)])

    def _operator_line(self, key: str, text: str) -> None:
        """An operator's line, at most one per ``key`` per OPERATOR_LOG_EVERY_S (a flood of requests)."""
        line = self._operator_lines.line(key, text, now_ns())
        if line:
            self.log(line)

    # -- pieces of a cycle -------------------------------------------------------------------------

    def _ingest(self, msgs: list, now: int) -> None:
        for m in msgs:
            if isinstance(m, Feedback):
                s = self.estimator.update(m)
                self.mcu_clock.update(s.t, self.link.arrival_ns(m))
                sampled = self.mcu_clock.host_ns(s.t)
                sent = self.arming.feedback(m, int(sampled), self.link.encoder.next_seq)
                if sent is not None:  # command sent -> first feedback sampled after the MCU took it
                    self.stats.cmd_latency_us.append((sampled - sent) * 1e-3)
                wd = bool(m.status & WATCHDOG_TRIPPED)
                if wd and not self._last_watchdog:
                    self.watchdog_trips += 1
                self._last_watchdog = wd
            elif isinstance(m, Log):
                self.arming.mcu_log(m, self._t)
            elif isinstance(m, Fault):
                try:
                    name = FaultCode(m.code).name.lower()
                except ValueError:
                    name = f"code_{m.code}"
                self.fault_events[name] = self.fault_events.get(name, 0) + 1

    def _reference(self, s: State, now: int, age_s: float, advance: bool = False
                   ) -> tuple[RefSample | None, RefSample]:
        """(reference at the measurement's time, reference for the controller now).

        The pose is extrapolated by the feedback's age (``estimator.predict``) before the
        tracking law compares it with the reference now; the logged tracking error compares the
        measured pose with the reference at the time it was measured.
        """
        measured_at, ref = self._source_reference(s, now, age_s, advance)
        return measured_at, clamped(ref, self.cfg.runtime.reference)  # one clamp for every source

    def _source_reference(self, s: State, now: int, age_s: float, advance: bool
                          ) -> tuple[RefSample | None, RefSample]:
        """The reference of the configured source, before the clamps of ``[reference]`` (``advance``:
        this cycle's committed sample, which moves a navigation input's speed ramp)."""
        if self.nav is not None:  # its speed rising within [reference] max_accel, as a path's launch
            v, omega, self._nav_why = self.nav.reference(now, s.delta)
            v, v_dot = self.nav_speed.step(v, now * 1e-9, commit=advance)
            return None, RefSample(self.ref_clock.t, s.x, s.y, s.theta, v, s.delta, omega, 0.0, v_dot, 0.0)
        assert self.trajectory is not None  # no navigation input: the trajectory is the source
        nominal = self.ref_clock.sample(self.trajectory)
        measured_at = rewind(nominal, min(age_s, self.ref_clock.t))
        if self.cfg.runtime.reference.mode != "tracking":
            return measured_at, nominal
        if self.cfg.predictor == "off" or not self.cfg.runtime.estimator.predict:
            p = predict(s, age_s, self.cfg.robot.L) if self.cfg.runtime.estimator.predict else s
            return measured_at, track(nominal, p.x, p.y, p.theta, p.delta, self.cfg.tracking)
        # Smith predictor (departure from the paper, jetson/control/predictor.py): the pose when this
        # cycle's command takes effect, the feedback's age plus the Mega's measured command lag after the
        # measurement, by the nominal model (Eq. 5, 19) over the commands in flight; tracked against the
        # reference of that moment
        lead = self.arming.health.lag_ms * 1e-3
        x, y, theta, delta, _, _ = self.predictor.predict([s.x, s.y, s.theta, s.delta, s.v, s.omega],
                                                          age_s + lead, now=now * 1e-9)
        ahead = self.ref_clock.sample(self.trajectory, lead)
        return measured_at, track(ahead, x, y, theta, delta, self.cfg.tracking)

    def _control(self, s: State, now: int, age_us: float, advance: bool = True) -> Control | None:
        """Reference, controller (Eq. 57) and duties for a new measurement; None if rejected.
        ``advance=False``: the same computation without committing the controller's sample."""
        ref_n, ref_c = self._reference(s, now, max(age_us, 0.0) * 1e-6, advance)
        r = self.controller.update(self.ref_clock.t, s.v, s.omega, s.delta, ref_c.v, ref_c.omega,
                                   ref_c.v_dot, ref_c.omega_dot, advance)  # sanitised: non-finite -> rejected
        if r.rejected:
            return None
        d = self.actuation.duties(r.torque_drive, r.torque_steer, s.v, s.omega, s.delta, s.battery_v,
                                  self.traction.limit)
        if advance:  # anti-windup: what the motors could not deliver of this committed sample
            self.controller.saturation(*d.saturated_channels)
            self._drive_force = d.torque_drive
        drive, steer = d.wire
        return Control(drive, steer, s.v - ref_c.v, s.omega - ref_c.omega, d.torque_drive, d.torque_steer, r,
                       ref_n, ref_c)

    def _rehearsal(self) -> tuple[Control, tuple[State, int, float]] | None:
        """What :meth:`_warm` rehearses: the held command and the input of its control (None: nothing,
        disarmed; the navigation input, with state of its own, is not rehearsed)."""
        if self._held is None or self._last_input is None or self.nav is not None:
            return None
        return self._held, self._last_input

    def _warm(self) -> None:
        """A dry run of the last control (nothing committed, nothing sent) before the deadline, so
        that the cycle's code is in the caches when the cycle starts (see FixedRateClock.wait)."""
        rehearsal = self._rehearsal()
        if rehearsal is None:
            return
        held, (s, now, age_us) = rehearsal
        self.pose.rehearse()
        c = self._control(s, now, age_us, advance=False)
        self.supervisor.violation(s)
        encode(Command(self.link.encoder.next_seq, held.drive, held.steer, self.arming.flags(True)))
        rec = self._record(0.0, Mode.ARMED, s, c, (0, 0), 0.0, 0.0, age_us, None)
        self.telemetry.rehearse(rec)

    def _report_mcu(self, s: State) -> None:
        """Once per connection: what the MCU says before anything moves; ``--arm``'s request at the
        first one (start-up never resets: an e-stop latched there waits for the operator's reset)."""
        battery = f"{s.battery_v:.2f} V" if s.battery_v > 0 else "not measured (battery_mv = 0)"
        estop = ("LATCHED (reset it: [r], clmr reset, or the reset button)" if s.status & Status.ESTOP
                 else "clear")
        peer = self.link.peer
        fw = f"firmware {peer.fw_major}.{peer.fw_minor}.{peer.fw_patch}, " if peer is not None else ""
        self.log(f"runtime: link up on {self.port}: {fw}e-stop {estop}, battery {battery}, "
                 f"status 0x{s.status:04x}, faults 0x{s.faults:04x}")
        self._reported_mcu = True
        if not self._arm_at_connect:
            return
        self._arm_at_connect = False
        if s.status & Status.ESTOP:
            self.start_refused = "estop_latched"
            self.log("runtime: e-stop latched at the Mega: press r to reset (or run clmr reset, or press the "
                     "reset button), then arm; start-up never resets it")
            return
        if self._start_superseded:  # a disarm or an e-stop before the first connection
            self._start_dropped()
            return
        if not self.home_before_arm and not self.pose.calibrating_gyro(self._imu):
            self.submit([Request("arm", Source.START)])
            return
        self._start_wait = 0
        self._start_when_homed()

    @property
    def _start_superseded(self) -> bool:
        """The supervisor dropped its pending requests since --arm was given: so is --arm's."""
        return self.supervisor.dropped != self._start_drops

    def _start_dropped(self) -> None:
        """A stop, a link loss or a reset before ``--arm``'s request was made (before the first
        connection, or while it waited for the robot at rest: homing, the gyro's bias): it is
        forgotten like every pending arm request (``Supervisor.drop_requests``), so that only a new
        arm request arms the robot."""
        self._start_wait = -1
        why = self.supervisor.reason
        self.log(f"runtime: --arm's request, held for the first connection or the robot at rest, is dropped "
                 f"({why}: a stop, a link loss or a reset drops every pending arm); arm again ([a])")

    def _start_when_homed(self) -> None:
        """``--arm``'s request, once the steering zero has HOME_BEFORE_ARM pot readings at rest (0.01 deg;
        ``clmr sil``) and the gyro's bias is known to ``[pose_filter] start_bias_dps`` (an IMU reading); at
        most HOME_WAIT_SAMPLES feedback samples waited: a pot that never reads does not hold the run."""
        waiting = (self.home_before_arm and self.estimator.homing_before_arm) or \
            self.pose.calibrating_gyro(self._imu)
        if waiting and self._start_wait < HOME_WAIT_SAMPLES:
            self._start_wait += 1
            return
        self._start_wait = -1
        self.submit([Request("arm", Source.START)])

    def _poll_inputs(self, now: int) -> None:
        """The navigation input (its newest reference, its requests) and the control socket."""
        requests: list[Request] = []
        if self.nav is not None:
            self.nav.poll(now)
            source = Source.ROS if self.nav.name == "ros" else Source.UDP
            requests += [Request(kind, source) for kind in self.nav.take_requests()]
        if requests:
            self.submit(requests)
        if self.control is not None:
            self.control.poll(self._control_request)

    def _control_request(self, request: Request | None, why: str) -> dict[str, Any]:
        """One request of the control socket (``clmr reset``), acted on now; the answer."""
        accepted = False
        if request is not None:
            accepted = self.submit([request]) is not None
            why = self.arming.last_refusal
        sup = self.supervisor
        return {"accepted": accepted, "why": why, "mode": sup.mode.value, "reason": sup.reason,
                "link_up": self.link.up, "resets": [dict(e.__dict__) for e in sup.resets[-10:]],
                "resets_total": len(sup.resets)}

    def _send_command(self, drive: int, steer: int, flags: int, now: int) -> int | None:
        seq = self.link.send(Command(self.link.encoder.next_seq, drive, steer, flags), now)  # seq preset
        self.arming.sent(seq, flags, now)
        return seq

    # -- the loop --------------------------------------------------------------------------------

    def run(self, duration_s: float | None = None, progress: Callable[[Progress], None] | None = None,
            should_stop: Callable[[], bool] | None = None,
            operator: Callable[[], str] | None = None) -> dict[str, Any]:
        """Run until ``duration_s`` of tracked reference time (0/None: until Ctrl-C or ``should_stop``).

        A run with a duration also ends at a latched supervisor trip (``ended_by``), and at the
        latest ``1.5 x duration + loop.give_up_s`` after the first arm request (or after the start
        if none came); without a reference it reports the link for ``duration_s`` and ends.
        ``operator`` is polled every cycle for a request (``arm``, ``disarm``, ``estop`` or '').
        """
        rt = self.cfg.runtime
        duration = rt.loop.duration_s if duration_s is None else duration_s
        with realtime(rt.loop.realtime_priority, rt.loop.cpu) as problems, no_gc_pauses():
            for problem in problems:
                self.log(f"runtime: realtime setup: {problem}")
            return self._run(duration, progress, should_stop, operator)

    def ends(self, duration: float, t: float, wall_cap: float) -> bool:
        """A run with a duration is over: tracked it, tripped, gave up, or had nothing to follow."""
        if duration <= 0:
            return False
        if self.start_refused:
            self.log("runtime: stopping: the e-stop was latched at start (a run with a duration cannot wait "
                     "for the operator's reset)")
            return True
        if self.supervisor.latched:
            self.ended_by = self.supervisor.reason
            self.log(f"runtime: stopping: supervisor trip {self.ended_by} at t = {t:.2f} s")
            return True
        if not self.has_reference:
            return t >= duration
        since = self.first_grant_t if self.first_grant_t is not None else 0.0
        return self.ref_clock.t >= duration - 1e-9 or t - since >= wall_cap

    def _run(self, duration: float, progress: Callable[[Progress], None] | None,
             should_stop: Callable[[], bool] | None, operator: Callable[[], str] | None) -> dict[str, Any]:
        rt = self.cfg.runtime
        self.open_logs(duration)
        clock = self._loop_clock = FixedRateClock(self.rates.period_us * 1000,
                                                  spin_ns=int(rt.loop.spin_us * 1000))
        await_guard_ns = clock.spin_ns + int(rt.loop.phase_margin_us * 1000)
        wall_cap = 1.5 * duration + rt.loop.give_up_s if duration > 0 else math.inf
        next_progress = 0.0
        t = 0.0
        try:
            while True:
                # idle reading the port, so that feedback arrival times are known (clock sync); stop a
                # guard before the warm-up's start (its lead before the spin: an idle that ended at the
                # spin less the guard, not counting the lead, started 0.8 ms warm-ups 0.3-0.7 ms before
                # the deadline, 100 Hz period error p99 309 us against 29), the phase lock's arrivals
                # after it: the spin's watch reads those, and stops before the deadline
                self.link.await_bytes(clock.idle_until(await_guard_ns))
                # a Feedback in the spin read then; a warm-up only with a control to rehearse
                warm = self._warm if self._rehearsal() is not None else None
                tick = clock.wait(warm, self.link.read_arrived)
                t = (tick.deadline_ns - clock.t0_ns) * 1e-9
                mode = self.step(tick, t, operator() if operator is not None else "").mode
                if rt.loop.phase_lock:
                    self._lock_phase(clock, tick)
                # the logs in the idle time, leaving the spin margin and the warm-up before it free
                self.drain_logs(clock.idle_until(), t)
                if progress is not None and t >= next_progress:
                    next_progress = t + PROGRESS_EVERY_S
                    progress(Progress(t, self.ref_clock.t, mode.value, self.supervisor.reason, self._ex,
                                      self._ey, self.link.up))
                if self.link.fatal:
                    self.log(f"runtime: stopping: {self.link.fatal}")
                    break
                if self._given_up(tick.deadline_ns):
                    break
                if self.ends(duration, t, wall_cap):
                    break
                if should_stop is not None and should_stop():
                    break
        except KeyboardInterrupt:  # Ctrl-C ends the run like its duration: motors stopped, summary
            self.log("runtime: interrupted")
            self.interrupted = True
        finally:
            self._stop_motors()
            self.close_logs()
            if self.nav is not None:
                try:
                    self.nav.close()
                except Exception as exc:  # noqa: BLE001 - the summary and the exit code come first
                    self.log(f"runtime: closing the {self.nav.name} input: {type(exc).__name__}: {exc}")
            if self.control is not None:
                self.control.close()
        self.summary = self._summary(t)
        return self.summary

    def _given_up(self, now: int) -> bool:
        """The link was up and has been lost for ``[link] give_up_after_s``: the run ends (said once)."""
        limit = self.cfg.runtime.link.give_up_after_s
        lost = self.link.lost_for_s(now)
        if limit <= 0.0 or lost < limit:
            return False
        st = self.link.stats
        self.gave_up = (f"the link was lost for {lost:.1f} s ([link] give_up_after_s = {limit:g}): "
                        f"{st.open_failures} open attempts failed; last: {st.last_error}")
        self.log(f"runtime: stopping: {self.gave_up}")
        return True

    def drain_logs(self, until_ns: int, t: float) -> None:
        """The logs' work in the loop's idle time, until host ns ``until_ns`` (run time ``t``): the MCAP
        log's records into its writer's pipe (never blocking), the CSV rows, the summary
        checkpoint's steps (every 5 s)."""
        if self._mcaplog is not None:
            self._mcaplog.drain(until_ns)
        if self._cyclelog is not None:
            self._cyclelog.drain(until_ns)
        if self._folder is not None:
            self._folder.drain(until_ns, t)

    def close_logs(self) -> list[str]:
        """The run's end for the sinks: no checkpoint after this one, every sink closed (what is
        queued written); the problems (a full disk), each logged once, also in :attr:`log_problems`."""
        if self._folder is not None:
            self._folder.stop()
        problems = []
        for sink in self.sinks:
            problem = sink.close()
            if problem:  # a failed log: the error and the cycles not logged
                self.log(f"runtime: {problem}")
                problems.append(problem)
        self.log_problems.extend(problems)
        return problems

    def open_logs(self, duration: float) -> None:
        """The run folder's logs as sinks, first in line: ``cycles.csv`` and (``[loop] mcap_log``)
        ``run.mcap``, fsync'd off this thread by the folder (locked while the run lasts; summary.json
        "finished": false now, a checkpoint every 5 s). :meth:`run` opens them; a caller of
        :meth:`step` on its own clock does (then :meth:`drain_logs` and :meth:`close_logs`)."""
        self._cyclelog = self._mcaplog = self._folder = None
        self.log_problems = []
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._folder = RunFolder(self.out_dir, self.stats,
                                 lambda at, stats: self._summary(at, stats, write=False), self.log)
        self._cyclelog = CycleLog(self.out_dir / "cycles.csv", COLUMNS, report=self.log)
        logs: list[CycleSink] = [CsvSink(self._cyclelog)]
        if self.cfg.runtime.loop.mcap_log:
            self._mcaplog = run_log(self.out_dir / "run.mcap", self, duration)
            logs.append(self._mcaplog)
        self._folder.watch(self._cyclelog, self._mcaplog)
        self.sinks[:0] = logs

    def step(self, now: int | Tick, t: float | None = None, request: str = "") -> Step:
        """One cycle, the one :meth:`run` runs every period: read and assess, control if armed, send
        the Command, record (to :attr:`sinks`). ``now``: the cycle's deadline in host ns on
        :attr:`clock` (or run()'s :class:`Tick`); ``t``: its run time (None: since the first step);
        ``request``: an operator's request acted on first (``arm``, ``disarm``, ``estop``, ``reset``)."""
        tick = now if isinstance(now, Tick) else Tick(0, now, now, 0)
        if t is None:
            if self._t0_ns is None:
                self._t0_ns = tick.deadline_ns
            t = (tick.deadline_ns - self._t0_ns) * 1e-9
        self._t = t
        if request:
            self.operator(request)
        return self._cycle(tick, t, self.rates.period_us * 1000)

    def _lock_phase(self, clock: FixedRateClock, tick: Tick) -> None:
        """Slew the deadlines so that each falls ``phase_margin_us`` after a feedback's arrival.

        The Mega samples FEEDBACK on its own clock at the control period; left alone, the loop
        could wake just before each arrival and always act on a measurement one period old. The
        arrival time of the newest sample on the host clock comes from the MCU clock sync; the
        grid moves by at most 1/20 of a period per cycle, so no deadline is skipped.
        """
        s = self.estimator.state if self.link.up else None
        if s is None or s.samples < PHASE_LOCK_AFTER or self.mcu_clock.offset_ns is None:
            return
        period = clock.period_ns
        arrival = self.mcu_clock.host_ns(s.t)
        margin = self.cfg.runtime.loop.phase_margin_us * 1000
        err = (tick.deadline_ns - arrival - margin + period / 2) % period - period / 2
        step = max(-period / 20, min(period / 20, PHASE_LOCK_GAIN * err))
        clock.slew(-round(step))

    def _cycle(self, tick: Tick, t: float, period_ns: int) -> Step:
        """One cycle: read and assess, control if armed, send the command, record."""
        st, now = self.stats, tick.wake_ns
        st.missed += tick.skipped
        self._t = t
        if self._prev_deadline is not None:  # time since the last cycle, skipped deadlines included
            gap_s = (tick.deadline_ns - self._prev_deadline) * 1e-9
            self.ref_clock.advance(gap_s, self._armed_prev)
            self.supervisor.host_gap(t, gap_s)  # a host frozen past the resume window: a new arm needed
        self._prev_deadline = tick.deadline_ns
        s = self._state = self._read(now)
        age_us = (now - self.mcu_clock.host_ns(s.t)) * 1e-3 if s is not None else math.inf
        was_armed = self.supervisor.armed
        mode = self._assess(t, s, age_us, now)
        control, fresh = None, False
        if mode is Mode.ARMED and s is not None:
            control, fresh = self._armed(t, s, now, age_us, was_armed)
            mode = self.supervisor.mode
        flags = self.arming.flags(control is not None)
        enable = bool(flags & ENABLE)
        drive, steer = (control.drive, control.steer) if enable and control is not None else (0, 0)
        if not enable:
            self._held = None
        seq = self._send_command(drive, steer, flags, now) if self.link.port is not None else None
        end = self.clock()
        if end > tick.deadline_ns + period_ns:
            st.missed += 1
        st.cycles += 1
        st.deadlines += 1 + tick.skipped
        self._armed_prev = enable
        rec = self._record(t, mode, s, control, (drive, steer), tick.period_error_ns * 1e-3,
                           (end - now) * 1e-3, age_us, seq)
        self._consume(rec, fresh and control is not None and control.ref_n is not None, tick.deadline_ns)
        return Step(t, mode, rec)

    def _read(self, now: int) -> State | None:
        """This cycle's frames and navigation input; the estimate (None while the link is down)."""
        msgs = self.link.poll(now)
        if self.link.up and not self._was_up:  # a new connection: the MCU may have restarted
            rt = self.cfg.runtime  # the first feedback tells: odometry bridged, or reset and re-homed
            self.estimator.reconnect(self.mcu_clock, self.link.arrival_ns, log=self.log,
                                     max_gap_s=rt.estimator.bridge_gap_s, max_speed=rt.supervisor.max_speed)
            self.mcu_clock.reset()
            self.arming.connected(self.link.encoder.next_seq)
            self._last_watchdog = False
            self._reported_mcu = False
        if self._start_wait >= 0 and self._start_superseded:
            self._start_dropped()
        self._was_up = self.link.up
        self._ingest(msgs, now)
        if self.estimator.discontinuity:  # the odometry could not continue: the MCU restarted, or too long
            self.supervisor.mcu_restarted(self._t, self.estimator.discontinuity)
            self.estimator.discontinuity = ""
            self.imu.reset()
            self.pose.restart()
        self._poll_inputs(now)
        s = self.estimator.state if self.link.up else None
        fb = self.estimator.last_feedback
        if s is not None and fb is not None and s.samples != self._imu_sample:  # each new feedback
            self._imu_sample = s.samples
            self._imu = self.imu.update(s.t, fb)  # the gyro's bias learnt whenever the robot stands
            self.pose.update(s, self.estimator.travel, self._imu)  # odometry + gyro: the fused pose
        if s is not None:
            self._take_pose_fixes(now)
            s = self.pose.state if self.pose.state is not None and self.pose.state.samples == s.samples else s
        if s is not None and not self._reported_mcu:
            self._report_mcu(s)
        elif s is not None and self._start_wait >= 0 and s.samples != self._start_seen:
            self._start_seen = s.samples  # one step per new feedback sample
            self._start_when_homed()
        return s

    def _take_pose_fixes(self, now: int) -> None:
        """The pose fixes that arrived (UDP, the ROS node's /clmr/pose_fix), applied where they were taken."""
        fixes = self.pose_fixes.poll(now) if self.pose_fixes is not None else []
        if self.nav is not None:
            fixes += self.nav.take_pose_fixes()
        for hf in fixes:
            self.pose.fix(hf, self.mcu_clock.offset_ns)

    def _assess(self, t: float, s: State | None, age_us: float, now: int) -> Mode:
        """The supervisor's mode for this cycle (with what the MCU's echoes acknowledge, and the
        command-lag and link-fault checks); a command_lag trip drops the backlog of our writes, so
        that the stop goes out first."""
        mode = self.arming.assess(t, self.link.up, age_us, s, self.link.encoder.next_seq, now)
        if self.arming.lag_tripped:
            self.link.discard_output()
        if self.supervisor.granted and self.first_grant_t is None:
            self.first_grant_t = t
        return mode

    def _armed(self, t: float, s: State, now: int, age_us: float, was_armed: bool
               ) -> tuple[Control | None, bool]:
        """(this cycle's control, whether it is new): the controller on a new measurement, else
        the last command held (zero-order hold; the next measurement gets the controller with the
        longer interval as its time step). A rejected sample trips the supervisor: (None, False)."""
        if not was_armed:  # a navigation input's speed ramps from the robot's own
            self.nav_speed.reset(s.v)
        if not was_armed and self.ref_clock.arm():  # first arm, or after a pause: start afresh
            self.controller.reset()
            self.traction.reset()
            self._drive_force = 0.0
            if self.trajectory is not None and self.ref_clock.resyncs:  # after a pause: on from rest
                t_near = nearest_time(self.trajectory, s.x, s.y, self.ref_clock.t)
                self.ref_clock.resume_from(t_near, ramp_time(self.trajectory.sample(t_near).v,
                                                          self.cfg.runtime.reference.max_accel))
        if s.samples == self._controlled_sample and self._held is not None:
            self.stats.armed_cycles += 1
            return self._held, False
        grip = self.traction.update(s.t, s.v, self._drive_force,
                                    None if self._imu is None else self._imu.accel_x)
        if grip.onset:
            self.supervisor.note("wheelspin", t)
        if self.slide.update(s.t, self.pose.yaw_rate(self._imu), s.v, s.delta):
            self.supervisor.note("slide", t)
        if grip.trip:
            self.supervisor.trip("traction", t)
            return None, False
        control = self._control(s, now, age_us)
        if control is None:
            self.supervisor.trip("nonfinite", t)
            return None, False
        self._held, self._controlled_sample = control, s.samples
        self.predictor.push(control.torque_drive, control.torque_steer, now * 1e-9, restart=not was_armed)
        self._last_input = (s, now, age_us)
        self.stats.armed_cycles += 1
        return control, True

    def _consume(self, rec: CycleRecord, tracked: bool, deadline_ns: int) -> None:
        """The record to the summary's statistics, then to every sink, stamped with the deadline."""
        self.stats.add(rec, tracked)
        if tracked:
            self._ex, self._ey = rec.x - rec.x_r, rec.y - rec.y_r
        for sink in self.sinks:
            sink.append(rec, deadline_ns)

    def _nav_status(self) -> NavStatus:
        """What the navigation stack is told besides odometry (built only when an input sends)."""
        st, sup, s = self.stats, self.supervisor, self.estimator.state
        stamp = int(self.mcu_clock.host_ns(s.t)) if s is not None and self.link.up else 0
        pe = st.period_error_us[-1] if len(st.period_error_us) else math.nan
        cu = st.compute_us[-1] if len(st.compute_us) else math.nan
        age = st.feedback_age_us[-1] if len(st.feedback_age_us) else math.nan
        nav = self.nav
        return NavStatus(stamp, sup.mode.value, sup.reason, sup.latched, self.link.up,
                         self._nav_why if sup.armed else "", pe, cu, age, st.missed, st.cycles,
                         nav.accepted if nav else 0, nav.rejected if nav else 0)

    def _record(self, t: float, mode: Mode, s: State | None, c: Control | None, duties: tuple[int, int],
                perr: float, compute_us: float, age_us: float, seq: int | None) -> CycleRecord:
        """This cycle's :class:`CycleRecord` (NaN where the cycle has no value)."""
        lat = self.stats.cmd_latency_us[-1] if len(self.stats.cmd_latency_us) else math.nan
        fb = self.estimator.last_feedback if s is not None else None  # the sample ``s`` is of
        return cycle_record(t, self.ref_clock.t, mode, s, c, duties,
                            Timing(perr, compute_us, age_us, lat, self.stats.missed, seq),
                            self.estimator.samples, fb, self.pose.variances())

    def _stop_motors(self) -> None:
        if self.link.port is None:
            return
        for _ in range(STOP_FRAMES):
            self._send_command(0, 0, self._stop_flags, now_ns())
            time.sleep(0.002)
        self.link.close()

    def _pose_summary(self) -> dict[str, Any]:
        """The summary's ``pose_filter`` block: the filter's, and its UDP input's counters."""
        out = self.pose.as_dict()
        udp = self.pose_fixes
        if udp is not None:
            out["udp"] = {"port": udp.address[1], "received": udp.received,
                          "rejections": dict(udp.rejections.counts)}
        return out

    def _summary(self, t: float, stats: dict[str, float] | None = None, write: bool = True) -> dict[str, Any]:
        sup = self.supervisor
        extra = {"controller": self.cfg.controller, "port": self.port,
                 "reference": self.cfg.runtime.reference.source,
                 "reference_time_s": round(self.ref_clock.t, 3), "mcu_fault_events": dict(self.fault_events),
                 "ended_by": self.ended_by, "final_mode": sup.mode.value, "final_reason": sup.reason,
                 "armed_by_operator": self.first_grant_t is not None,
                 "warm_ups_left_out": 0 if self._loop_clock is None else self._loop_clock.warm_skipped,
                 "events": [e.__dict__ for e in self.supervisor.events[-50:]],
                 "resets": [e.__dict__ for e in self.supervisor.resets],
                 "requests_refused": dict(self.arming.refused), "start_refused": self.start_refused,
                 "link_health": self.arming.health.as_dict(),
                 "traction": {**self.traction.as_dict(), "slides": self.slide.slides},
                 "imu": {"reading": self._imu is not None, "gyro_bias_dps": math.degrees(self.imu.bias),
                         "gyro_bias_known": self.imu.bias_known},
                 "pose_filter": self._pose_summary(),
                 "run_logs": {"problems": list(self.log_problems),  # a full disk, a writer lost, drops
                              "mcap_dropped": 0 if self._mcaplog is None else self._mcaplog.dropped}}
        if self.nav is not None:
            extra[self.nav.name] = self.nav.counters()  # accepted, rejected per reason, timeouts
        link = self.link.report(self.clock())  # an outage still going on counted
        s = summarise(self.stats, rate_hz=self.rates.rate_hz, duration_s=t, link=link,
                      decoder=self.link.decoder.stats.as_dict(), supervisor_trips=self.supervisor.trips,
                      watchdog_trips=self.watchdog_trips, extra=extra, stats=stats)
        if self.out_dir is not None and write:  # atomically, "finished": true; a full disk is one line
            problem = write_summary(self.out_dir, s)
            if problem:
                self.log(f"runtime: {problem}")
                self.log_problems.append(problem)
            if self._folder is not None:
                self._folder.release()
        return s

    def plots(self) -> list[Path]:
        if self.out_dir is None:
            return []
        return plot_run(self.out_dir / "cycles.csv", self.out_dir)
