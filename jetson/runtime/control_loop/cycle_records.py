"""One cycle's :class:`~jetson.runtime.control_loop.cycle.CycleRecord`, built by field name from the
cycle's parts: the estimate, the control (if armed) and the timing (NaN where the cycle has none)."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from jetson.control.controllers import ControlResult
from jetson.reference import RefSample
from jetson.runtime.control_loop.cycle import CycleRecord
from jetson.runtime.control_loop.estimator import State
from jetson.runtime.control_loop.supervisor import Mode
from protocol import Feedback

MODE_CODE = {m: int(m.run_mode) for m in Mode}  # the cycle log's ``mode``: protocol.RunMode
NAN = math.nan


class Control(NamedTuple):
    """One cycle's control: the duties sent, the errors, the torques after the actuator limits,
    the controller's result, and the references (at the measurement's time, and tracked now)."""

    drive: int
    steer: int
    e_v: float
    e_omega: float
    torque_drive: float
    torque_steer: float
    law: ControlResult
    ref_n: RefSample | None
    ref_c: RefSample


class Timing(NamedTuple):
    """One cycle's timing and counters (us; ``cmd_seq`` None: no Command sent)."""

    period_error_us: float
    compute_us: float
    feedback_age_us: float
    cmd_latency_us: float
    missed: int
    cmd_seq: int | None


def cycle_record(t: float, t_ref: float, mode: Mode, s: State | None, c: Control | None,
                 duties: tuple[int, int], timing: Timing, samples: int, fb: Feedback | None,
                 pose_var: tuple[float, float, float] = (NAN, NAN, NAN)) -> CycleRecord:
    """The record of a cycle at run time ``t``: ``s`` the estimate (None: the link is down), ``c``
    the control (None: not armed, or held at zero), ``duties`` as sent (1e-4 of full scale),
    ``samples`` the estimator's sample count, ``fb`` the Feedback ``s`` is of, ``pose_var`` the
    fused pose's variances (x, y, theta)."""
    age = timing.feedback_age_us
    f: dict[str, Any] = dict(
        t=t, t_ref=t_ref, mode=MODE_CODE[mode], armed=int(mode is Mode.ARMED),
        x=NAN, y=NAN, theta=NAN, v=NAN, omega=NAN, delta=NAN, battery_v=NAN, status=0, faults=0,
        x_r=NAN, y_r=NAN, theta_r=NAN, v_r=NAN, omega_r=NAN, v_n=NAN, omega_n=NAN,
        e_v=NAN, e_omega=NAN, torque_drive=NAN, torque_steer=NAN, duty_drive=0.0, duty_steer=0.0,
        s_v=NAN, s_omega=NAN, k1_v=NAN, k1_omega=NAN, k2_v=NAN, k2_omega=NAN, eps_hat=NAN,
        period_error_us=timing.period_error_us, compute_us=timing.compute_us,
        feedback_age_us=age if math.isfinite(age) else NAN, cmd_latency_us=timing.cmd_latency_us,
        missed=timing.missed, cmd_seq=-1 if timing.cmd_seq is None else timing.cmd_seq, fb_seq=samples,
        feedback_seq=-1 if fb is None else fb.seq, mcu_time_us=-1 if fb is None else fb.mcu_time_us,
        var_x=NAN, var_y=NAN, var_theta=NAN)
    if s is not None:
        f.update(x=s.x, y=s.y, theta=s.theta, v=s.v, omega=s.omega, delta=s.delta, battery_v=s.battery_v,
                 status=s.status, faults=s.faults, var_x=pose_var[0], var_y=pose_var[1],
                 var_theta=pose_var[2])
    if c is not None:
        law, r, rc = c.law, c.ref_n, c.ref_c
        f.update(v_r=rc.v, omega_r=rc.omega, e_v=c.e_v, e_omega=c.e_omega, torque_drive=c.torque_drive,
                 torque_steer=c.torque_steer, duty_drive=duties[0] * 1e-4, duty_steer=duties[1] * 1e-4,
                 s_v=law.s_v, s_omega=law.s_omega, k1_v=law.k1_v, k1_omega=law.k1_omega, k2_v=law.k2_v,
                 k2_omega=law.k2_omega, eps_hat=law.eps_hat)
        if r is not None:  # the reference at the measurement's time (a trajectory's; none from nav)
            f.update(x_r=r.x, y_r=r.y, theta_r=r.theta, v_n=r.v, omega_n=r.omega)
    return CycleRecord(**f)
