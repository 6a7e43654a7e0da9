"""ESP32 entry point (MicroPython runs main.py at boot): forward Mega telemetry to the database.

Reads ``config.json`` from the device's flash (never from the repository: copy and edit
``config.example.json``). A crash is logged and the board resets after 5 s; a hang is caught by
the hardware watchdog (30 s).
"""

import time

import fwd_config
import hw_device
from fwd_loop import Loop, build


def main():
    cfg = fwd_config.load_file("config.json")
    hw_device.log("info", "config %r" % (fwd_config.redacted(cfg),))
    clock = hw_device.Clock()
    fwd = build(cfg, hw_device, clock=clock)
    loop = Loop(fwd, hw_device.Uart(cfg["uart"]), hw_device, hw_device.Link(cfg, clock))
    loop.run()


try:
    main()
except Exception as exc:  # noqa: BLE001 (last resort on the device: log, then reset)
    hw_device.log("error", "forwarder stopped: %r; resetting in 5 s" % (exc,))
    time.sleep(5)
    import machine
    machine.reset()
