"""ESP32 adapters (MicroPython): UART, Wi-Fi with reconnect, NTP wall clock, HTTP, threads, watchdog.

Imported only on the device (it needs ``machine`` and ``network``); ``hw_host`` is its CPython twin.
"""

import _thread
import time

import machine
import network
import ntptime

from http11 import Http  # noqa: F401  (the device's HTTP client: one kept-alive TLS connection)

# MicroPython's embedded ports count time from 2000-01-01; the database wants Unix time
EPOCH_OFFSET = 946684800 if time.gmtime(0)[0] == 2000 else 0


def log(level, text):
    print("forwarder %s: %s" % (level, text))


def lock():
    return _thread.allocate_lock()


def start_thread(fn):
    _thread.stack_size(8192)
    return _thread.start_new_thread(fn, ())


class Clock:
    """Ticks from ``time.ticks_ms`` (wrapping); the wall clock only once NTP has set it."""

    def __init__(self):
        self.synced = False
        self.synced_at = 0

    def ticks_ms(self):
        return time.ticks_ms()

    def ticks_diff(self, a, b):
        return time.ticks_diff(a, b)

    def ticks_add(self, a, d):
        return time.ticks_add(a, d)

    def sleep_ms(self, ms):
        time.sleep_ms(ms)

    def wall_ms(self):
        if not self.synced:
            return None
        if hasattr(time, "time_ns"):
            return time.time_ns() // 1000000 + EPOCH_OFFSET * 1000
        return (time.time() + EPOCH_OFFSET) * 1000

    def utc(self, wall_ms):
        return time.gmtime(wall_ms // 1000 - EPOCH_OFFSET)

    def sync(self, host):
        ntptime.host = host
        ntptime.settime()           # sets the RTC to UTC; raises OSError on timeout
        self.synced = True
        self.synced_at = time.ticks_ms()


class Uart:
    def __init__(self, cfg):
        self.uart = machine.UART(cfg["id"], baudrate=cfg["baud"], rx=cfg["rx"], tx=cfg["tx"],
                                 rxbuf=cfg["rxbuf"])
        self.errors = 0

    def read(self):
        n = self.uart.any()
        if not n:
            time.sleep_ms(2)
            return b""
        return self.uart.read(n) or b""


class Link:
    """Wi-Fi station: reconnects with backoff (1 s doubling to 30 s), syncs NTP, feeds the watchdog."""

    def __init__(self, cfg, clock, watchdog_ms=30000):
        self.cfg, self.clock = cfg, clock
        self.wlan = network.WLAN(network.STA_IF)
        self.wlan.active(True)
        self._next_try = time.ticks_ms()
        self._backoff = 1000
        self._ntp_next = time.ticks_ms()
        self.reconnects = 0
        self.wdt = machine.WDT(timeout=watchdog_ms)

    def up(self):
        self.wdt.feed()
        now = time.ticks_ms()
        if not self.wlan.isconnected():
            if time.ticks_diff(now, self._next_try) >= 0:
                wifi = self.cfg["wifi"]
                try:
                    self.wlan.disconnect()
                    self.wlan.connect(wifi["ssid"], wifi["password"])
                except OSError as exc:
                    log("warning", "Wi-Fi connect failed: %r" % (exc,))
                self.reconnects += 1
                self._next_try = time.ticks_add(now, self._backoff)
                self._backoff = min(30000, self._backoff * 2)
            return False
        self._backoff = 1000
        if time.ticks_diff(now, self._ntp_next) >= 0:
            try:
                self.clock.sync(self.cfg["ntp_host"])
                self._ntp_next = time.ticks_add(now, self.cfg["ntp_resync_s"] * 1000)
            except OSError as exc:
                log("warning", "NTP failed: %r" % (exc,))
                self._ntp_next = time.ticks_add(now, 10000)
        return True
