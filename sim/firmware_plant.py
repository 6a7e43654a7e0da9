"""The real Mega firmware on a simulated ATmega2560: build, start and drive the simavr harness.

:class:`FirmwareHarness` builds the firmware ELF and the harness (``make -C arduino``), starts
``arduino/build/pil_harness`` and speaks its control channel (stdin/stdout lines, see
arduino/README.md). The firmware's UART0 is a real pseudo-terminal: open :attr:`port_path` with
pyserial, exactly like the Mega's USB serial port. :class:`FirmwarePlant` closes the loop: it reads
the measured PWM duties and direction/enable pins, runs the SIL device's actuator and robot model
on them and injects the resulting encoder edges.
"""

from __future__ import annotations

import queue
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

ARDUINO_DIR = Path(__file__).resolve().parent.parent / "arduino"
BUILD_DIR = ARDUINO_DIR / "build"
ELF = BUILD_DIR / "clmr_firmware.elf"
HARNESS = BUILD_DIR / "pil_harness"
F_CPU_HZ = 16_000_000
HOST_BAUD = 1_000_000  # the firmware's Serial rate (hal.h kHostBaud); a pty ignores it


class HarnessError(RuntimeError):
    """The harness could not be built or started, or it answered with an error."""


def build(targets: tuple[str, ...] = ("all", "harness")) -> None:
    """Build the firmware and the harness (incremental; raises HarnessError with make's output)."""
    r = subprocess.run(["make", "-C", str(ARDUINO_DIR), *targets], capture_output=True, text=True)
    if r.returncode != 0:
        raise HarnessError(f"make {' '.join(targets)} failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")


@dataclass(frozen=True)
class PwmReading:
    """One ``pwm``/``measure`` answer: duty in [0, 1] of each OC pin over the window, pin states."""

    cycle: int
    duty: tuple[float, float]
    dir_high: tuple[bool, bool]
    enable: tuple[bool, bool]
    last_fall: tuple[int, int]
    level: tuple[bool, bool]
    hz: tuple[float, float]

    @property
    def t_us(self) -> float:
        return self.cycle * 1e6 / F_CPU_HZ

    def signed_duty(self, ch: int) -> float:
        """Duty with the direction pin's sign, 0 when the bridge is disabled."""
        if not self.enable[ch]:
            return 0.0
        return self.duty[ch] if self.dir_high[ch] else -self.duty[ch]


class FirmwareHarness:
    """A running ``pil_harness`` process (context manager). The CPU is held until :meth:`go`."""

    def __init__(self, elf: Path = ELF, *, speed: float = 1.0, battery_mv: int = 12000,
                 steer_mv: int = 2500, build_first: bool = True, timeout_s: float = 10.0):
        if build_first:
            build()
        if not Path(elf).exists() or not HARNESS.exists():
            raise HarnessError(f"missing {elf} or {HARNESS}: run make -C arduino all harness")
        self.timeout_s = timeout_s
        self._lock = threading.Lock()
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._stderr = tempfile.TemporaryFile()  # a pipe nobody drains would stall the harness
        self.proc = subprocess.Popen(
            [str(HARNESS), str(elf), "--speed", str(speed), "--battery-mv", str(battery_mv),
             "--steer-mv", str(steer_mv)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr, text=True, bufsize=1)
        threading.Thread(target=self._read_lines, daemon=True).start()
        first = self._readline()
        if not first.startswith("uart "):
            self.close()
            raise HarnessError(f"harness did not start: {first!r}")
        self.port_path = first.split(maxsplit=1)[1]

    # -- control channel -------------------------------------------------------------------------

    def _read_lines(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line.strip())
        self._lines.put(None)  # EOF: the harness exited

    def _readline(self, timeout_s: float | None = None) -> str:
        try:
            line = self._lines.get(timeout=self.timeout_s if timeout_s is None else timeout_s)
        except queue.Empty:
            raise HarnessError("harness did not answer in time") from None
        if line is None:
            self._lines.put(None)
            self.proc.wait()
            raise HarnessError(f"harness exited (code {self.proc.returncode}): {self.stderr_text()[-2000:]}")
        return line

    def stderr_text(self) -> str:
        """What the harness (and libsimavr) wrote to stderr so far."""
        self._stderr.seek(0)
        return self._stderr.read().decode(errors="replace")

    def ctl(self, line: str, timeout_s: float | None = None) -> list[str]:
        """Send one control command; return the words of its ``ok`` reply (HarnessError on ``err``)."""
        with self._lock:
            if self.proc.poll() is not None:
                raise HarnessError(f"harness is not running (code {self.proc.returncode})")
            assert self.proc.stdin is not None
            self.proc.stdin.write(line + "\n")
            self.proc.stdin.flush()
            reply = self._readline(timeout_s)
        words = reply.split()
        if not words or words[0] != "ok":
            raise HarnessError(f"{line!r}: {reply}")
        return words[1:]

    def go(self) -> None:
        self.ctl("go")

    def time_us(self) -> float:
        return float(self.ctl("time")[1])

    def cycle(self) -> int:
        return int(self.ctl("time")[0])

    def run_us(self, us: float) -> int:
        """Advance simulated time by ``us`` (at the harness's pace); returns the cycle reached."""
        return int(self.ctl(f"run {us}", timeout_s=self.timeout_s + us * 1e-6 * 10)[0])

    def edges(self, ch: int, n: int, period_us: float) -> None:
        """Queue ``n`` quadrature edges (signed) on encoder ``ch`` (0 drive, 1 steer)."""
        self.ctl(f"enc {ch} {int(n)} {period_us}")

    def edges_state(self) -> tuple[tuple[int, int], tuple[int, int]]:
        """(pending per channel, emitted per channel)."""
        w = [int(x) for x in self.ctl("encq")]
        return (w[0], w[1]), (w[2], w[3])

    def wait_edges(self, timeout_s: float = 10.0) -> tuple[int, int]:
        """Block until no edges are pending; returns the emitted totals."""
        deadline = time.monotonic() + timeout_s
        while True:
            pending, emitted = self.edges_state()
            if pending == (0, 0):
                return emitted
            if time.monotonic() > deadline:
                raise HarnessError(f"edges still pending: {pending}")
            time.sleep(0.005)

    @staticmethod
    def _pwm(words: list[str]) -> PwmReading:
        w = words
        return PwmReading(int(w[0]), (float(w[1]), float(w[2])), (w[3] == "1", w[4] == "1"),
                          (w[5] == "1", w[6] == "1"), (int(w[7]), int(w[8])), (w[9] == "1", w[10] == "1"),
                          (float(w[11]), float(w[12])))

    def pwm(self) -> PwmReading:
        """Duties since the previous pwm()/measure()."""
        return self._pwm(self.ctl("pwm"))

    def measure(self, us: float) -> PwmReading:
        """Duties over the next ``us`` microseconds of simulated time."""
        return self._pwm(self.ctl(f"measure {us}", timeout_s=self.timeout_s + us * 1e-6 * 10))

    def last_rx_delimiter_cycle(self) -> int:
        return int(self.ctl("rx")[0])

    def last_output_write_cycle(self) -> int:
        return int(self.ctl("out")[0])

    def uart1(self) -> bytes:
        """Bytes the firmware sent on Serial1 (to the ESP32) since the last call."""
        w = self.ctl("uart1")
        return b"" if w[0] == "-" else bytes.fromhex(w[0])

    def peek(self, addr: int) -> int:
        return int(self.ctl(f"peek {addr:#x}")[0])

    def pin(self, port: str, bit: int, level: int) -> None:
        self.ctl(f"pin {port} {bit} {level}")

    def adc(self, ch: int, mv: int) -> None:
        self.ctl(f"adc {ch} {mv}")

    def profile(self, addr: int) -> None:
        self.ctl(f"prof {addr:#x}")

    def profile_result(self) -> tuple[int, int, int, int]:
        """(calls, min, median, max) cycles per call of the profiled address."""
        n, lo, med, hi = (int(x) for x in self.ctl("profq"))
        return n, lo, med, hi

    def resets(self) -> int:
        return int(self.ctl("resets")[0])

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                assert self.proc.stdin is not None
                self.proc.stdin.write("quit\n")
                self.proc.stdin.flush()
                self.proc.wait(timeout=2)
            except (OSError, subprocess.TimeoutExpired, ValueError):
                self.proc.kill()
                self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout, self._stderr):
            if f is not None:
                try:
                    f.close()
                except OSError:
                    pass

    def __enter__(self) -> FirmwareHarness:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def symbol_address(name_part: str, elf: Path = ELF) -> int:
    """Byte address of the first ELF symbol whose demangled name contains ``name_part`` (avr-nm)."""
    out = subprocess.run(["avr-nm", "-C", str(elf)], capture_output=True, text=True, check=True).stdout
    for line in out.splitlines():
        parts = line.split(maxsplit=2)
        if len(parts) == 3 and parts[1] in "TtWw" and name_part in parts[2]:
            return int(parts[0], 16)
    raise HarnessError(f"no symbol matching {name_part!r} in {elf}")

