"""The forwarder's main loop, shared by the device (``main.py``) and host mode (``fwd_host.py``).

``build(cfg, hw, uart)`` wires a :class:`forwarder.Forwarder` from a checked configuration and a
hardware module (``hw_host`` or ``hw_device``). ``Loop`` runs it: a UART reader (its own thread
when the platform has threads, so a slow HTTPS request never stalls the UART) and the sender,
which keeps Wi-Fi up, the clock synced and the batches going.
"""

from forwarder import Forwarder, StaticToken, Uplink


def make_auth(cfg, hw, http, clock, log):
    auth = cfg["auth"]
    if auth["token"]:
        return StaticToken(auth["token"])
    from auth_password import PasswordAuth, endpoints
    sign_in, refresh = endpoints(auth["auth_url"], auth["token_url"])
    return PasswordAuth(http, clock, auth["api_key"], auth["email"], auth["password"],
                        cfg["http_timeout_ms"] / 1000.0, log, sign_in_url=sign_in, refresh_url=refresh)


def build(cfg, hw, clock=None, http=None):
    clock = clock if clock is not None else hw.Clock()
    http = http if http is not None else hw.Http(cfg["tls"]["ca_file"], cfg["tls"]["insecure"])
    auth = make_auth(cfg, hw, http, clock, hw.log)
    uplink = Uplink(http, cfg["database_url"], cfg["robot"], auth, cfg["http_timeout_ms"] / 1000.0)
    return Forwarder(cfg, uplink, clock, hw.lock(), hw.log)


class Loop:
    def __init__(self, fwd, uart, hw, link=None):
        self.fwd, self.uart, self.hw = fwd, uart, hw
        self.link = link if link is not None else hw.Link()
        self.running = True
        self.reader = None
        self.errors = 0

    def _trouble(self, where, exc):
        """An unexpected exception costs one pass, never the loop: logged and counted."""
        self.errors += 1
        if self.errors <= 10 or self.errors % 100 == 0:
            self.hw.log("error", "%s: %r (%d so far)" % (where, exc, self.errors))
        self.fwd.clock.sleep_ms(50)

    def read_once(self):
        try:
            data = self.uart.read()
            if data:
                self.fwd.ingest(data)
            return data
        except Exception as exc:  # noqa: BLE001 (the UART reader must survive anything)
            self._trouble("reading the UART", exc)
            return b""

    def _read_forever(self):
        while self.running:
            self.read_once()

    def start_reader(self):
        """Read the UART in a thread if the platform has one; False means read inline."""
        try:
            self.reader = self.hw.start_thread(self._read_forever)
        except (AttributeError, ImportError, OSError, RuntimeError):
            self.reader = None
        return self.reader is not None

    def step(self):
        """One pass of the sender; returns True if it sent a batch (call again at once then)."""
        if self.reader is None:
            self.read_once()
        try:
            if not self.link.up():
                return False
            return self.fwd.pump()
        except Exception as exc:  # noqa: BLE001 (the sender must survive anything)
            self._trouble("sending", exc)
            return False

    def run(self, sleep_ms=5):
        threaded = self.start_reader()
        clock = self.fwd.clock
        while self.running:
            if not self.step():
                if threaded:
                    clock.sleep_ms(sleep_ms)

    def drain(self, timeout_ms):
        """After a stop: keep sending until the backlog is empty or ``timeout_ms`` has passed."""
        clock = self.fwd.clock
        end = clock.ticks_add(clock.ticks_ms(), timeout_ms)
        while len(self.fwd.backlog) and clock.ticks_diff(end, clock.ticks_ms()) > 0:
            if self.link.up() and self.fwd.pump():
                continue
            clock.sleep_ms(10)
        return len(self.fwd.backlog) == 0
