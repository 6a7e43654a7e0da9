"""What the SIL device needs of its plant: the interface both engines' plants satisfy.

``sim/device/device_server.py`` (the device) reads of its ``self.plant``: ``advance(t, outputs)`` before every
event (the outputs held since the last one act until ``t``), ``battery_v`` (the battery frame),
``sensors()`` (the feedback), ``reboot()`` (an MCU restart: the counters restart where the robot
stands) and ``snapshot()`` (the device's snapshot, as ``dataclasses.asdict``); ``t`` is the plant's
own clock (seconds since boot), which ``advance`` moves.

``sim/device/pil_board.py`` (the real firmware on simavr) reads more of the model plant's attributes to
extrapolate its encoders between steps (``travel``, ``v``, ``delta``, ``omega``, ``delta_max``,
``drive_enc``, ``encoder_offsets``, ``cfg``): :class:`BoardPlant` adds them; both engines' plants
have them (the MuJoCo plant inherits the model plant's sensing).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:  # annotations only: importing this module imports no plant
    from jetson.motor import Encoder
    from sim.device.actuated_robot import PlantState
    from sim.device.device_config import DeviceConfig
    from sim.device.firmware_model import Outputs, Sensors


@runtime_checkable
class SilPlant(Protocol):
    """The SIL device's plant (``Device.plant``)."""

    t: float  # s since boot; advance() moves it
    battery_v: float  # the pack's terminal voltage now (V)

    def advance(self, t: float, out: Outputs) -> None:
        """Integrate to time ``t`` with the H-bridges held at ``out``."""

    def sensors(self) -> Sensors:
        """What the MCU reads now (counts, battery sense, potentiometer, end stop)."""

    def snapshot(self) -> PlantState:
        """The true state now (pose of the rear axle's centre, speeds, currents, battery)."""

    def reboot(self) -> None:
        """The MCU restarts: its counters restart at zero where the robot stands."""


@runtime_checkable
class BoardPlant(SilPlant, Protocol):
    """What ``sim/device/pil_board.py`` also reads to extrapolate the encoders between plant steps."""

    cfg: DeviceConfig
    travel: float
    v: float
    delta: float
    omega: float
    delta_max: float
    drive_enc: Encoder
    steer_enc: Encoder
    encoder_offsets: tuple[int, int]
