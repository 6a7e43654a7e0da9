"""A model-based state predictor (Smith-predictor style) for a loop with delay.

A command computed from a measurement reaches the plant ``horizon`` seconds later (USB serial,
scheduling, transport), and the measured velocities lag the state by ``lag`` (half the velocity
estimate's window). Until the command takes effect the plant is driven by the commands already in
flight: the predictor integrates the nominal model (Eq. 5, 19: :func:`jetson.dynamics.state_derivative`)
from the measurement over those commands, so that the controller acts on the state at the moment its
command takes effect (and compares it with the reference of that moment).

Departure from the paper (its law assumes the state is measured and the torque applied at once;
jetson/control/README.md, sim/README.md): the controller reads the predicted state, not the measured
one. The model error it leaves is the plant's departure from the nominal model over one horizon, the
reason for the rate- and delay-aware gains (:mod:`jetson.control.tuning`) that remain.

Commands are assumed held for one control ``period`` each (zero-order hold), the latest first; a
``horizon`` may differ per run (a batch of runs: arrays of shape (N,), ``xp=ARRAY``). A command pushed
with its send time (``push(T1, T2, at)``, the robot's runtime) is held instead until the next one was
sent, and ``predict(..., now=)`` places the commands by their age at ``now``: a cycle that held its
command (no new feedback) or came late keeps its true share of the horizon.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from jetson.dynamics import ModelConstants, RobotParams, accelerations, state_derivative
from jetson.ops import SCALAR

MAX_HORIZON_S = 0.5  # longest horizon kept (the commands of 0.5 s in flight)


class StatePredictor:
    """``predict(state, horizon, lag)`` from the measured ``[x, y, θ, δ, v, ω]``; ``push(T1, T2)``
    after each committed control sample (the command just issued); ``reset()`` at every (re-)arm.
    ``lag``: the velocities' lag when ``predict`` is given none (half the velocity window)."""

    def __init__(self, robot: RobotParams | None = None, period: float = 0.01,
                 max_horizon: float = MAX_HORIZON_S, xp=SCALAR, lag: float = 0.0, kernel: Any = None):
        if not (period > 0.0 and math.isfinite(period)):
            raise ValueError(f"predictor: period must be > 0 s, got {period!r}")
        robot = robot or RobotParams()
        self.model = ModelConstants.of(robot)
        self.delta_max = robot.delta_max
        self.period = period
        self.max_horizon = max_horizon
        self.depth = int(math.ceil(max_horizon / period - 1e-9)) + 1  # commands kept
        self.xp = xp
        self.lag = lag
        # arrays of runs: jetson.control.kernels' predict_runs (compiled: the robustness batches) with
        # the same results as the numpy path below to rounding (numpy's SIMD tan/sin/cos, libm's)
        self.kernel: Any = kernel if xp is not SCALAR else None
        self._mk = self.kernel.model_of(self.model) if self.kernel is not None else None
        self.reset()

    def reset(self) -> None:
        """No command in flight (the plant sees zero until the first one arrives)."""
        self._cmds: list = []  # (T1, T2), the latest first
        self._sent: list = []  # their send times (s; None: one period apart)

    def push(self, torque_drive, torque_steer, at: float | None = None, restart: bool = False) -> None:
        """The command of this control sample (what the plant will get ``horizon`` from now). ``at``:
        when it is sent (s, the clock of ``predict``'s ``now``); ``restart``: the commands before it
        were stops (the robot was not driving), forgotten as by :meth:`reset`."""
        if restart:
            self.reset()
        self._cmds.insert(0, (torque_drive, torque_steer))
        self._sent.insert(0, at)
        del self._cmds[self.depth:], self._sent[self.depth:]

    def predict(self, state, horizon, lag=None, now: float | None = None) -> list:
        """The state ``horizon`` seconds after the measurement ``state`` (``[x, y, θ, δ, v, ω]``, whose
        ``v, ω`` are ``lag`` seconds old; None: the predictor's ``lag``): the nominal model over the
        commands in flight, RK4 over each command's share of the interval. Floats, or arrays of runs
        (``horizon`` per run). ``now``: the time the next command is sent (s, the clock of ``push``'s
        ``at``; floats only): the commands are placed by their send times instead of one period apart."""
        xp = self.xp
        lag = self.lag if lag is None else lag
        horizon = xp.clip(horizon, 0.0, self.max_horizon)
        if self.kernel is not None and now is None:
            return self._predict_runs(state, horizon, float(lag))
        x, y, th, de, v, om = state
        for T1, T2, start, stop in self._in_flight(horizon, float(lag), now):
            if lag > 0.0:  # the velocities' own lag: [-lag, 0), δ and the pose as measured
                h = xp.maximum(xp.minimum(stop, 0.0) - xp.maximum(start, -lag), 0.0)
                v, om = self._velocities(de, v, om, T1, T2, h)
            h = xp.maximum(stop - xp.maximum(start, 0.0), 0.0)
            x, y, th, de, v, om = self._step([x, y, th, de, v, om], T1, T2, h)
        return [x, y, th, de, v, om]

    def _predict_runs(self, state, horizon, lag: float) -> list:
        """:meth:`predict` of a batch through the kernel: the commands of :meth:`_in_flight` as one
        array, the runs' states as another."""
        q = np.stack([np.asarray(a, dtype=float) for a in np.broadcast_arrays(*state)])
        n_runs = q.shape[1]
        hz = np.broadcast_to(np.asarray(horizon, dtype=float), (n_runs,))
        n = self._commands_needed(float(hz.max()) + lag)
        cmds = np.zeros((n, 2, n_runs))
        for j, (T1, T2) in enumerate(self._cmds[:n]):
            cmds[j, 0], cmds[j, 1] = T1, T2
        out = np.empty_like(q)
        self.kernel.predict_runs(self._mk, self.delta_max, self.period, lag, cmds, np.ascontiguousarray(hz),
                                 q, out)
        return list(out)

    def _in_flight(self, horizon, lag: float, now: float | None) -> list:
        """``(T1, T2, start, stop)`` per command in flight, the oldest first: the command acts over
        ``[start, stop)`` relative to the measurement, the next one to be sent from ``horizon`` on
        (before the first command: zero)."""
        cmds, xp = self._cmds, self.xp
        if now is not None and all(at is not None for at in self._sent):
            out, stop = [], horizon  # command j acts from its send time's age before the next one's
            for (T1, T2), at in zip(cmds, self._sent):
                start = horizon - max(now - at, 0.0)
                out.append((T1, T2, start, stop))
                if start <= -lag:
                    return out[::-1]
                stop = start
            if stop > -lag:
                out.append((0.0, 0.0, -lag, stop))
            return out[::-1]
        E = self.period
        n = self._commands_needed(float(xp.maximum(horizon, 0.0) if xp is SCALAR else horizon.max()) + lag)
        # command j (0: the latest, issued one period ago) acts over [horizon - (j+1) E, horizon - j E),
        # relative to the measurement (none before the first: zero); the oldest first
        return [(*(cmds[j] if j < len(cmds) else (0.0, 0.0)), horizon - (j + 1) * E, horizon - j * E)
                for j in range(n - 1, -1, -1)]

    def _commands_needed(self, longest: float) -> int:
        """How many commands one period apart act over the ``longest`` interval before the next."""
        return int(math.ceil(longest / self.period - 1e-9))

    def _velocities(self, de, v, om, T1, T2, h):
        """``(v, ω)`` after ``h`` seconds at the steering angle ``de`` (RK4 of Eq. 19)."""
        k, xp = self.model, self.xp
        a1, b1 = accelerations(k, de, v, om, T1, T2, xp)
        a2, b2 = accelerations(k, de, v + 0.5 * h * a1, om + 0.5 * h * b1, T1, T2, xp)
        a3, b3 = accelerations(k, de, v + 0.5 * h * a2, om + 0.5 * h * b2, T1, T2, xp)
        a4, b4 = accelerations(k, de, v + h * a3, om + h * b3, T1, T2, xp)
        return v + h / 6.0 * (a1 + 2.0 * (a2 + a3) + a4), om + h / 6.0 * (b1 + 2.0 * (b2 + b3) + b4)

    def _step(self, s, T1, T2, h):
        """One RK4 step of Eq. 5 and 19 of length ``h`` (float or per run), then the steering stop."""
        k, xp = self.model, self.xp

        def f(q):
            return state_derivative(k, q[2], q[3], q[4], q[5], T1, T2, xp)

        k1 = f(s)
        k2 = f([a + 0.5 * h * b for a, b in zip(s, k1)])
        k3 = f([a + 0.5 * h * b for a, b in zip(s, k2)])
        k4 = f([a + h * b for a, b in zip(s, k3)])
        out = [a + h / 6.0 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
        dm = self.delta_max  # the steering's hard stop (an inelastic stop, as the plant's)
        de = xp.clip(out[3], -dm, dm)
        out[5] = xp.where((de != out[3]) & (out[5] * out[3] > 0.0), 0.0, out[5])
        out[3] = de
        return out
