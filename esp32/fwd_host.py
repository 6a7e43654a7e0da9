"""Host mode: the ESP32 forwarder on CPython (pyserial + http.client), for the SIL stack and tests.

Command line (from the repository root)::

    python esp32/fwd_host.py --config my-forwarder.json --serial /dev/pts/7 \\
        --database-url http://127.0.0.1:9000 --robot clmr-01

The token may also come from the environment variable ``CLMR_FORWARDER_TOKEN`` (so it never
appears in a process listing). SIGTERM or Ctrl-C stops it after a short drain of the backlog;
the last line on stdout is then the final counters as JSON.

From Python::

    import fwd_host                           # with esp32/ on sys.path (see FORWARDER_DIR)
    fwd = fwd_host.start({"database_url": url, "robot": "clmr-01", "auth": {"token": tok},
                      "serial": {"port": "/dev/pts/7"}})
    fwd.stats()                               # accepted, sent, dropped, backlog, failures, ...
    fwd.stop()                                # drains up to 2 s, then stops the threads
"""

import argparse
import json
import os
import signal
import sys
import threading

FORWARDER_DIR = os.path.dirname(os.path.abspath(__file__))
if FORWARDER_DIR not in sys.path:
    sys.path.insert(0, FORWARDER_DIR)

import fwd_config  # noqa: E402  (the device's flat module layout)
import hw_host  # noqa: E402
from fwd_loop import Loop, build  # noqa: E402

TOKEN_ENV = "CLMR_FORWARDER_TOKEN"


class Running:
    """A forwarder running in two threads of this process (UART reader and sender)."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.forwarder = build(cfg, hw_host)
        self.uart = hw_host.Uart(cfg["serial"]["port"], cfg["serial"]["baud"], hw_host.log)
        self.loop = Loop(self.forwarder, self.uart, hw_host)
        self._thread = threading.Thread(target=self.loop.run, name="forwarder", daemon=True)
        self._thread.start()

    def wait_open(self, timeout_s=5.0):
        """True once the serial port is open (bytes written before that may be lost)."""
        return self.uart.opened.wait(timeout_s)

    def stats(self):
        out = self.forwarder.stats()
        out["serial_errors"] = self.uart.errors
        out["serial_opens"] = self.uart.opens
        return out

    def stop(self, drain_ms=2000):
        """Stop reading, send what is left for up to ``drain_ms``, stop; returns the counters."""
        if self.loop.running:
            self.loop.running = False
            self._thread.join(timeout=10)
            if self.loop.reader is not None:
                self.loop.reader.join(timeout=2)
            self.loop.drain(drain_ms)
            self.uart.close()
        return self.stats()


def start(cfg):
    """Check ``cfg`` (the device's config.json keys, plus ``serial.port``) and start forwarding."""
    cfg = fwd_config.check(cfg)
    if not cfg["serial"]["port"]:
        raise ValueError("config: serial.port is required in host mode")
    return Running(cfg)


def _watch_parent(pid, done):
    """Set ``done`` once ``pid`` is no longer this process's parent (it died: we were reparented)."""
    while not done.wait(0.5):
        if os.getppid() != pid:
            done.set()
            hw_host.log("warning", "parent process %d is gone: stopping" % pid)


def main(argv=None):
    p = argparse.ArgumentParser(prog="esp32/fwd_host.py",
                                description="the ESP32 telemetry forwarder on a host")
    p.add_argument("--config", help="JSON file with the device's config keys (config.example.json)")
    p.add_argument("--serial", help="serial port (the SIL device's telemetry pty, or the Mega's Serial1)")
    p.add_argument("--baud", type=int, help="baud rate (default %d)" % fwd_config.TABLES["serial"]["baud"])
    p.add_argument("--database-url", help="database base URL (https://... or http://127.0.0.1:PORT)")
    p.add_argument("--robot", help="robot id (default %s)" % fwd_config.DEFAULT_ROBOT_ID)
    p.add_argument("--parent", type=int, default=0,
                   help="stop (after the drain) when the process with this pid is no longer our parent")
    args = p.parse_args(argv)
    try:
        raw = {}
        if args.config:
            with open(args.config) as fh:
                raw = json.loads(fh.read())
        raw.setdefault("serial", {})
        raw.setdefault("auth", {})
        if args.serial:
            raw["serial"]["port"] = args.serial
        if args.baud:
            raw["serial"]["baud"] = args.baud
        if args.database_url:
            raw["database_url"] = args.database_url
        if args.robot:
            raw["robot"] = args.robot
        if os.environ.get(TOKEN_ENV):
            raw["auth"]["token"] = os.environ[TOKEN_ENV]
        running = start(raw)
    except (OSError, ValueError) as exc:
        print("esp32/fwd_host.py: %s" % exc, file=sys.stderr)
        return 2
    hw_host.log("info", "forwarding %s -> %s as %s" % (running.cfg["serial"]["port"],
                                                      running.cfg["database_url"], running.cfg["robot"]))
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGINT, lambda *_: done.set())
    if args.parent:
        threading.Thread(target=_watch_parent, args=(args.parent, done), daemon=True).start()
    running.wait_open()
    print("ready", flush=True)
    done.wait()
    counters = running.stop()
    try:
        print(json.dumps(counters), flush=True)
    except (OSError, ValueError):            # nobody reads our stdout any more
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
