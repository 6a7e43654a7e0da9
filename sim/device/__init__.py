"""The SIL device: a plant that emulates the Arduino Mega over a real pseudo-terminal.

Start one programmatically (the runtime, ``clmr sil``, tests and benches use exactly this)::

    from sim.device import start_device, DeviceConfig, load_device_config

    dev = start_device()                        # defaults; or start_device(load_device_config("robot.toml"))
    dev.port                                    # stable path, open it with pyserial like /dev/ttyACM0
    dev.telemetry_port                          # Serial1 side: relayed TELEMETRY frames come out here
    ...                                         # run the runtime against dev.port
    dev.stop()                                  # or: with start_device() as dev: ...

``start_device(cfg, process=True)`` runs the device in a child process (the default: its real-time
loop then never competes with the runtime for the GIL); ``process=False`` runs it in a daemon
thread of this process (cheaper to start, fine for tests that do not measure timing). Both
handles have the same methods:

* ``snapshot() -> dict``: now, as plain data: ``plant`` (t, x, y, theta, delta, v, omega, travel,
  battery_v, currents, forces, at_stop), ``outputs`` (drive_duty, steer_duty in [-1, 1], coast,
  brake), ``armed``, ``estop``, ``estop_input``, ``watchdog_tripped``, ``status``/``faults`` bits,
  ``last_cmd_seq``, ``last_cmd_t``/``tripped_t`` (device times of the last accepted Command and of
  the last watchdog trip), ``config`` (the Config in force), ``firmware`` counters (commands,
  stale_commands, watchdog_trips, arms, feedbacks, feedback_overruns, ...), ``decoder`` counters
  of the device's receiver (crc_errors, framing_errors, ...), ``rx``/``tx`` link counters (dropped,
  corrupted, lost_silent, overflow), ``port`` (present, vanishes, returns, path), ``resets``,
  ``booting``, ``relay_dropped``, ``reset_button``, ``eeprom_latch`` (the e-stop latch that a
  restart keeps), ``rx_path`` (the Mega's receive path: host_in, garbage_offered, garbage_in,
  overruns, taken, chain, ring, garbage_bytes_per_s), ``physics`` (the plant's engine),
  ``feedback_timing`` (Feedbacks sent and late: :mod:`sim.device.feedback_timing`). ``t`` and all
  times are seconds on the device's clock.
* Fault injection, now: ``set_faults(drop_rate=0.01, corrupt_rate=0.01, direction="both",
  latency_ms=2.0, jitter_ms=0.5)`` (keys of ``[device.faults]``, validated; returns the new
  settings); ``outage(seconds)`` (every byte lost both ways, the port stays);
  ``vanish(seconds, reboot=False)`` (the port and its path disappear, the opener's reads/writes
  fail; it returns after ``seconds``, or on ``appear()``; ``reboot=True`` restarts the MCU as a USB
  power cycle would: counters at zero, disarmed, boot Hello, the e-stop latch kept);
  ``estop_input(True/False)`` presses or releases the board's hardware e-stop input;
  ``press_reset_button(hold_s=0.05)`` presses its reset push-button; ``flood(bytes_per_s,
  seconds=None)`` offers garbage into the MCU's receive path ahead of the host's bytes (None: until
  ``flood(0)``; :mod:`sim.device.mcu_rx`); ``reboot()`` restarts the MCU now (the latch kept).
* The same faults from config (``DeviceConfig.device.faults``, TOML ``[device.faults]``) apply from
  boot; ``outage_at_s``/``vanish_at_s`` schedule them at a device time. The Section 4.2
  disturbance is ``[device.disturbance] enabled = true, channels = "drive" | "both"``; the plant's
  initial state is ``[device.initial]`` (:func:`paper_initial_state` gives Section 4's).

Config: :func:`load_device_config` reads robot.toml's ``[robot]``, ``[motors]``, ``[encoders]`` (the
same sections the runtime reads) and the device-only ``[device]``; :func:`parse_assignments` reads
``--faults k=v,...`` strings. Change a sub-section with ``cfg.with_device(faults=FaultParams(...))``.

Wire behaviour (as the firmware): see :mod:`sim.device.firmware_model`. In short: FEEDBACK streams at
the Config's period from boot; arming needs a compatible Hello, then a Command with ENABLE after
one without (an ENABLE rising edge; the first ENABLE after a Hello counts); only a Command with a
newer seq than the last is accepted (a Hello resets the numbering); the command watchdog disarms
and latches WATCHDOG_TRIPPED until the next arming; Config only while disarmed. The e-stop (a
Command with ESTOP, or ``estop_input(True)``) latches, across MCU restarts too: only a reset
request (a RESET rising edge without ESTOP, or a press of the reset button) once the input has
been released for 100 ms clears it, and a reset never arms (the next ENABLE rising edge does).
``[device.firmware] reset_on_open = true`` makes every opening of the port reset the MCU, as the
real board does through DTR (then ``boot_s`` of silence and a boot Hello).
"""

from __future__ import annotations

from .device_config import (
    DeviceConfig,
    DisturbanceParams,
    FaultParams,
    FirmwareParams,
    InitialState,
    SchedulingParams,
    WireParams,
    device_config,
    fault_params,
    load_device_config,
    paper_initial_state,
    parse_assignments,
)
from .device_server import Device
from .process import DeviceProcess, DeviceProcessError

DeviceHandle = Device | DeviceProcess


def start_device(cfg: DeviceConfig | None = None, *, process: bool = True,
                 name: str = "ttyCLMR0", physics: str | None = None) -> DeviceHandle:
    """Start a SIL device and return its handle (``.port``, ``.telemetry_port``, ``.stop()``, faults).

    ``process=True``: in a child process (stopped with the handle, or when this process dies);
    ``process=False``: in a daemon thread of this process. ``physics``: the plant's engine ("model",
    "mujoco"), replacing ``[device.physics] engine`` (None: ``cfg``'s); the process gets it in its config.
    """
    from sim.physics.factory import require_engine, with_engine

    cfg = with_engine(cfg or DeviceConfig(), physics)
    require_engine(cfg.device.physics.engine)
    if process:
        return DeviceProcess(cfg, name=name)
    return Device(cfg, name=name).start()


__all__ = [
    "Device", "DeviceConfig", "DeviceHandle", "DeviceProcess", "DeviceProcessError", "DisturbanceParams",
    "FaultParams", "FirmwareParams", "InitialState", "SchedulingParams", "WireParams", "device_config",
    "fault_params", "load_device_config", "paper_initial_state", "parse_assignments", "start_device",
]
