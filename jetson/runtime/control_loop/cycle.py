"""One control cycle's record: the one shape the CSV log, the telemetry frames and the summary read.

The field order is the CSV's column order (``cycles.csv``: others read it by name; keep names and
order). A value a cycle does not have (no reference while disarmed) is NaN in the record; the
telemetry path, which carries finite numbers only, sends the last finite value instead
(:func:`telemetry_frames`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from protocol import TelemetryControl, TelemetryState

F32_MAX = 3.4028234663852886e38  # the largest float32: telemetry floats are f32 on the wire


class CycleRecord(NamedTuple):
    """One cycle, in ``cycles.csv`` column order."""

    t: float  # run time of the cycle's deadline (s)
    t_ref: float  # reference time (advances only while armed)
    mode: int  # protocol.RunMode
    armed: int
    x: float  # estimated state (NaN while the link is down)
    y: float
    theta: float
    v: float
    omega: float
    delta: float
    x_r: float  # reference at the measurement's time
    y_r: float
    theta_r: float
    v_r: float  # reference the controller tracked (tracking law included)
    omega_r: float
    v_n: float  # nominal reference velocities at the measurement's time
    omega_n: float
    e_v: float  # e = w − w_r (Eq. 22)
    e_omega: float
    torque_drive: float  # Eq. 57, after the actuator limits
    torque_steer: float
    duty_drive: float  # duty sent, fraction of full scale
    duty_steer: float
    s_v: float  # Eq. 24
    s_omega: float
    k1_v: float  # Eq. 33
    k1_omega: float
    k2_v: float
    k2_omega: float
    eps_hat: float  # Eq. 34
    battery_v: float
    status: int
    faults: int
    period_error_us: float
    compute_us: float
    feedback_age_us: float
    cmd_latency_us: float
    missed: int
    cmd_seq: int
    fb_seq: int  # the estimator's sample count (advances with each new feedback sample)
    feedback_seq: int  # the newest Feedback's own header seq (u16; -1: none yet)
    mcu_time_us: int  # its MCU time, micros() at the sample (u32, wraps; -1: none yet)
    var_x: float  # the fused pose's variances (m^2, m^2, rad^2; NaN: the odometry alone, no filter)
    var_y: float
    var_theta: float


COLUMNS = CycleRecord._fields


def _sat(x: float, lo: int, hi: int) -> int:
    if not math.isfinite(x):
        return hi
    return int(max(lo, min(hi, round(x))))


def duty_percent(duty: float) -> int:
    """A duty (fraction of full scale) as the telemetry's whole percent: rounded half away from
    zero from the Command's whole 1e-4 units (a duty of -450 units is -5 %, whatever the float's
    last bit), saturated to +-100; a non-finite one (no command) is 0."""
    if not math.isfinite(duty):
        return 0
    units = round(duty * 1e4)
    percent = (abs(units) + 50) // 100
    return int(max(-100, min(100, percent if units >= 0 else -percent)))


def wire_safe(rec: CycleRecord, last: list[float]) -> CycleRecord:
    """``rec`` with every float finite and within f32: a non-finite one becomes the last finite
    value of its field (``last``, updated; 0 before any)."""
    out = list(rec)
    for i, v in enumerate(out):
        if isinstance(v, float):
            if math.isfinite(v):
                out[i] = last[i] = min(max(v, -F32_MAX), F32_MAX)
            else:
                out[i] = last[i]
    return CycleRecord._make(out)


def telemetry_frames(rec: CycleRecord, seq: int, sample: int, reason: int) -> tuple[TelemetryState,
                                                                                     TelemetryControl]:
    """TelemetryState + TelemetryControl of a wire-safe record (``reason``: protocol.StopReason); the
    duties are the record's, the cycle's Command (0 when it sent none), in whole percent."""
    sample &= 0xFFFFFFFF
    st = TelemetryState(seq=seq, sample=sample, t_ms=_sat(rec.t * 1e3, 0, 0xFFFFFFFF), x=rec.x, y=rec.y,
                        theta=rec.theta, v=rec.v, omega=rec.omega, delta=rec.delta, x_r=rec.x_r, y_r=rec.y_r,
                        v_r=rec.v_r, omega_r=rec.omega_r, duty_drive=duty_percent(rec.duty_drive),
                        duty_steer=duty_percent(rec.duty_steer))
    tc = TelemetryControl(seq=(seq + 1) & 0xFFFF, sample=sample, e_v=rec.e_v, e_omega=rec.e_omega,
                          torque_drive=rec.torque_drive, torque_steer=rec.torque_steer, k1_v=rec.k1_v,
                          k1_omega=rec.k1_omega, k2_v=rec.k2_v, k2_omega=rec.k2_omega, eps_hat=rec.eps_hat,
                          period_error_us=_sat(rec.period_error_us, -32768, 32767),
                          compute_us=_sat(rec.compute_us, 0, 65535),
                          deadline_misses=_sat(rec.missed, 0, 65535),
                          battery_mv=_sat(rec.battery_v * 1e3, 0, 65535),
                          status=rec.status, faults=rec.faults, mode=rec.mode, reason=reason)
    return st, tc
