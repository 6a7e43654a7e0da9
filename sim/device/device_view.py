"""What a person at the robot would see, for ``clmr device``: the wheels' turns, the steering, the stops.

:class:`WheelView` is fed the plant's true state (``Device.plant.snapshot()``) a few times per
second and says, as a person watching the robot on blocks would: how many turns the drive wheel has
made and which way it turns, the steering angle (+ left, REP-103) and whether it is against an end
stop. When a motion ends (the wheel or the steering stands for :data:`STAND_S`) it says what that
motion was: ``drive wheel: 2.72 turns forward`` or ``steering: from +37.9 deg to -38.0 deg (75.9 deg,
now at the right end stop)``: what ``clmr calibrate encoders`` asks (which way, how many turns, the
lock-to-lock angle). It is pure (no device, no clock): :func:`show` runs it against a device.

:func:`put_on_blocks` lifts the model plant: the chassis stays where it is (its pose does not move,
the IMU reads a robot at rest) while the wheels turn against the same load as on the floor.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from concurrent import futures
from dataclasses import dataclass
from typing import Any, TextIO

from .device_config import DeviceConfig, steer_stop_rad

STAND_S = 0.3  # a wheel or the steering standing this long ends its motion
WHEEL_MOVING_M_S = 1e-3  # rim speed above which the drive wheel turns
STEER_MOVING_RAD_S = math.radians(0.5)
IDLE_LINE_S = 5.0  # without a terminal, a status line at least this often while nothing moves
MIN_TURNS = 0.02  # a drive motion shorter than this is not told (a person would not see 7 deg of a tyre)
MIN_STEER_DEG = 0.5
AT_STOP_DEG = 0.1  # this close to an end stop's angle the steering is at the stop (pushed or not)


@dataclass
class _Motion:
    start: float  # travel (m) or angle (rad) where it began
    last_moving_t: float


def _follow(m: _Motion | None, moving: bool, start: float, t: float) -> tuple[_Motion | None, _Motion | None]:
    """One reading of a motion: (its state now, the motion if it ended with this reading). A motion
    begins at ``start`` when the reading moves and ends once it has stood ``STAND_S``."""
    if moving:
        m = m if m is not None else _Motion(start, t)
        m.last_moving_t = t
        return m, None
    if m is not None and t - m.last_moving_t >= STAND_S:
        return None, m
    return m, None


class WheelView:
    """The status line and the end-of-motion lines, from the plant's true state."""

    def __init__(self, cfg: DeviceConfig) -> None:
        self.radius = cfg.motors.wheel_radius_m
        self.stop_deg = math.degrees(steer_stop_rad(cfg))
        self.travel0: float | None = None
        self._drive: _Motion | None = None
        self._steer: _Motion | None = None
        self.turns = 0.0
        self.turns_per_s = 0.0
        self.delta_deg = 0.0
        self.at_stop = False
        self.mode = ""
        self._still: tuple[float, float] | None = None  # travel and angle at the last still reading
        self._stop_side = 0  # +1 at the left end stop, -1 at the right one

    def turns_of(self, travel_m: float) -> float:
        return travel_m / (2.0 * math.pi * self.radius)

    def update(self, t: float, plant: Any, mode: str = "") -> list[str]:
        """Take the plant's state at time ``t`` (a ``PlantState`` or its dict); returns the lines of
        motions that ended."""
        vals: dict[str, Any] = plant if isinstance(plant, dict) else vars(plant)
        travel, v, delta, omega = (float(vals[k]) for k in ("travel", "v", "delta", "omega"))
        if self.travel0 is None:
            self.travel0 = travel
        self.turns = self.turns_of(travel - self.travel0)
        self.turns_per_s = self.turns_of(v)
        self.delta_deg = math.degrees(delta)
        self.at_stop = bool(vals["at_stop"]) or abs(self.delta_deg) >= self.stop_deg - AT_STOP_DEG
        self.mode = mode
        still = self._still or (travel, delta)  # a motion starts where the last still reading was
        out = []
        side = (1 if self.delta_deg > 0 else -1) if self.at_stop else 0
        if side and side != self._stop_side:
            where = "left" if side > 0 else "right"
            out.append(f"steering: at the {where} end stop, {self.delta_deg:+.1f} deg")
        self._stop_side = side
        self._drive, ended = _follow(self._drive, abs(v) > WHEEL_MOVING_M_S, still[0], t)
        if ended is not None:
            moved = self.turns_of(travel - ended.start)
            way = "forward" if moved > 0 else "backward"
            if abs(moved) >= MIN_TURNS:
                out.append(f"drive wheel: {abs(moved):.2f} turns {way} (now {self.turns:+.2f} turns in all)")
        self._steer, ended = _follow(self._steer, abs(omega) > STEER_MOVING_RAD_S, still[1], t)
        if ended is not None:
            a, b = math.degrees(ended.start), self.delta_deg
            if abs(b - a) >= MIN_STEER_DEG:
                out.append(f"steering: from {a:+.1f} deg to {b:+.1f} deg ({abs(b - a):.1f} deg "
                           f"{'left' if b > a else 'right'}), now {self.where()}")
        self._still = (travel if abs(v) <= WHEEL_MOVING_M_S else still[0],
                       delta if abs(omega) <= STEER_MOVING_RAD_S else still[1])
        return out

    def where(self) -> str:
        """Where the steering points: an end stop, the centre, or left/right of it."""
        if self.at_stop:
            return f"at the {'left' if self.delta_deg > 0 else 'right'} end stop"
        if abs(self.delta_deg) < 0.05:
            return "centred"
        return f"{abs(self.delta_deg):.1f} deg {'left' if self.delta_deg > 0 else 'right'} of the centre"

    def moving(self) -> bool:
        return self._drive is not None or self._steer is not None

    def status(self) -> str:
        """One line: the wheel's turns and way, the steering's angle and stop, the board's mode."""
        if abs(self.turns_per_s) * 2.0 * math.pi * self.radius > WHEEL_MOVING_M_S:
            way = f"turning {'forward' if self.turns_per_s > 0 else 'backward'} {abs(self.turns_per_s):.2f}/s"
        else:
            way = "still"
        stop = (" LEFT STOP" if self.delta_deg > 0 else " RIGHT STOP") if self.at_stop else ""
        mode = f" | {self.mode}" if self.mode else ""
        return (f"wheel {self.turns:+8.2f} turns, {way:<24} steering {self.delta_deg:+6.1f} deg "
                f"(+ left){stop}{mode}")


def put_on_blocks(plant: Any) -> None:
    """The chassis on blocks: after every step the pose is put back (the wheels keep their speed and
    travel), and the IMU reads a robot at rest. The model plant only (the MuJoCo car rolls on its
    contacts: ValueError)."""
    from .actuated_robot import Plant
    from .imu_model import ImuTruth

    if type(plant) is not Plant:
        raise ValueError(f"--on-blocks needs the model plant (not {type(plant).__name__})")
    pose = (plant.x, plant.y, plant.theta)
    step = plant.step

    def step_on_blocks(dt: float, out: Any) -> None:
        step(dt, out)
        plant.x, plant.y, plant.theta = pose

    plant.step = step_on_blocks  # type: ignore[method-assign]
    plant.imu_truth = lambda h, v0, r0: ImuTruth()  # type: ignore[method-assign]


def mode_of(fw: Any) -> str:
    if fw.estop:
        return "E-STOP"
    return "armed" if fw.armed else "disarmed"


def show(device: Any, out: TextIO, *, tty: bool, until: Callable[[], bool], period_s: float = 0.05) -> None:
    """Print the view of ``device``, read every ``period_s``, until ``until()`` is true: on a terminal
    one status line redrawn every 0.1 s (the motions' lines above it); otherwise a line when the
    status changes (at most every 0.25 s) or every :data:`IDLE_LINE_S`, and the motions' lines. A device
    that stopped (or does not answer for 5 s) ends it: the caller reports why."""
    view = WheelView(device.cfg)

    def read(now: float) -> tuple[float, Any, str]:
        device.plant.advance(now, device.fw.outputs)
        return now, device.plant.snapshot(), mode_of(device.fw)

    last_line, last_t, drawn_t = "", -math.inf, -math.inf
    every = 0.1 if tty else 0.25
    try:
        while not until():
            try:
                t, state, mode = device.call(read)
            except (RuntimeError, TimeoutError, futures.TimeoutError):  # the device stopped, or hangs
                return
            ended = view.update(t, state, mode)
            line = view.status()
            text = ""
            if tty:
                text = "".join(f"\r\033[K{e}\n" for e in ended)
                if ended or t - drawn_t >= every:
                    text += f"\r\033[K{line}"
                    drawn_t = t
            else:
                text = "".join(e + "\n" for e in ended)
                if (line != last_line and t - last_t >= every) or t - last_t >= IDLE_LINE_S:
                    text += line + "\n"
                    last_line, last_t = line, t
            if text:
                out.write(text)
                out.flush()
            time.sleep(period_s)
    finally:
        if tty:
            out.write("\n")
            out.flush()
