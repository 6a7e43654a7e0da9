"""The real Mega firmware on a simulated ATmega2560: build, start and drive the simavr harness.

:class:`FirmwareHarness` builds the firmware ELF and the harness (``make -C arduino``), starts
``arduino/build/pil_harness`` and speaks its control channel (stdin/stdout lines, see
arduino/README.md). The firmware's UART0 is a real pseudo-terminal: open :attr:`port_path` with
pyserial, exactly like the Mega's USB serial port. :class:`FirmwarePlant` closes the loop: it reads
the measured PWM duties and direction/enable pins, runs the SIL device's actuator and robot model
on them and injects the resulting encoder edges.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import queue
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from jetson.motor import wrap_int32
from sim.device.actuated_robot import wired_count
from sim.device.device_config import DeviceConfig
from sim.device.firmware_model import Outputs
from sim.device.fw_headers import ADC_COUNTS, ADC_REF_MV, F_CPU_HZ, HOST_BAUD, pin_map  # noqa: F401  (re-exported)
from sim.device.mcu_rx import CHAIN_BYTES
from sim.device.process import close_quietly, wait_or_kill
from sim.physics.factory import make_plant
from sim.physics.plant_protocol import BoardPlant

ARDUINO_DIR = Path(__file__).resolve().parents[2] / "arduino"
BUILD_DIR = ARDUINO_DIR / "build"
ELF = BUILD_DIR / "clmr_firmware.elf"
HARNESS = BUILD_DIR / "pil_harness"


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
                 steer_mv: int = 2500, uart1_pty: bool = False, build_first: bool = True,
                 timeout_s: float = 10.0):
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
             "--steer-mv", str(steer_mv), "--bridge-bytes", str(CHAIN_BYTES),
             *(["--uart1-pty"] if uart1_pty else [])],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr, text=True, bufsize=1)
        self._reader = threading.Thread(target=self._read_lines, name="harness-reader", daemon=True)
        self._reader.start()
        first = self._readline()
        if not first.startswith("uart "):
            self.close()
            raise HarnessError(f"harness did not start: {first!r}")
        self.port_path = first.split(maxsplit=1)[1]
        self.uart1_path: str | None = None  # Serial1 (to the ESP32) as a pty of its own, if asked
        if uart1_pty:
            second = self._readline()
            if not second.startswith("uart1 "):
                self.close()
                raise HarnessError(f"harness did not open the UART1 pty: {second!r}")
            self.uart1_path = second.split(maxsplit=1)[1]

    # -- control channel -------------------------------------------------------------------------

    def _read_lines(self) -> None:
        assert self.proc.stdout is not None
        try:
            for line in self.proc.stdout:
                self._lines.put(line.strip())
        except (ValueError, OSError):  # closed by close() while reading
            pass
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

    def edges_over(self, ch: int, n: int, span_us: float, min_period_us: float) -> None:
        """Queue ``n`` more edges on ``ch`` and spread all pending ones over ``span_us`` (>= min apart)."""
        self.ctl(f"encspan {ch} {int(n)} {span_us} {min_period_us}")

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

    def imu_set(self, gyro_z: int, accel_x: int, accel_y: int) -> None:
        """The I2C IMU model's output registers (raw LSB, the part's axes) until the next call."""
        self.ctl(f"imu set {int(gyro_z)} {int(accel_x)} {int(accel_y)}")

    def estop_input(self, pressed: bool) -> int:
        """Open (True) or close the e-stop loop (pins.h); returns the cycle."""
        pins = pin_map()
        return int(self.ctl(f"pin {chr(pins['PORT_BRIDGE'])} {pins['BIT_ESTOP']} {int(bool(pressed))}")[0])

    def press_reset_button(self, hold_s: float = 0.05) -> int:
        """Press the reset button (pins.h) for ``hold_s`` of simulated time; returns the cycle."""
        return int(self.ctl(f"press {hold_s * 1e6}")[0])

    def reset_mcu(self) -> int:
        """An external reset (a DTR pulse, a power cycle): the firmware restarts, the EEPROM stays."""
        return int(self.ctl("reset")[0])

    def flood(self, bytes_per_s: float, seconds: float | None = None) -> None:
        """Garbage offered into UART0 at ``bytes_per_s`` (0: off) ahead of the host's bytes, for
        ``seconds`` of simulated time (None: until the next call)."""
        self.ctl(f"flood {float(bytes_per_s)} {0.0 if seconds is None else seconds * 1e6}")

    def flood_state(self) -> tuple[int, int, int, int]:
        """(garbage offered, garbage into the bridge, host bytes into the bridge, bytes in it now)."""
        a, b, c, d = (int(x) for x in self.ctl("floodq"))
        return a, b, c, d

    def profile(self, addr: int) -> None:
        self.ctl(f"prof {addr:#x}")

    def profile_result(self) -> tuple[int, int, int, int, int]:
        """(calls, min, median, max, total) cycles per call of the profiled address."""
        n, lo, med, hi, total = (int(x) for x in self.ctl("profq"))
        return n, lo, med, hi, total

    def resets(self) -> int:
        return int(self.ctl("resets")[0])

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                assert self.proc.stdin is not None
                self.proc.stdin.write("quit\n")
                self.proc.stdin.flush()
            except (OSError, ValueError):
                pass
            wait_or_kill(self.proc, 2.0)
        self._reader.join(timeout=1.0)  # it ends at the pipe's EOF
        close_quietly(self.proc.stdin, self.proc.stdout, self._stderr)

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



# ---------------------------------------------------------------------------------------------------
# The closed loop: measured PWM -> the SIL device's actuator and robot model -> encoder edges


def outputs_from(r: PwmReading) -> Outputs:
    """What the H-bridges do, from the pins: EN low = coast; EN high with no PWM = brake (the
    PWM + DIR + EN bridge shorts the motor); else the window's average duty signed by DIR."""
    if not (r.enable[0] or r.enable[1]):
        return Outputs(coast=True)
    drive, steer = r.signed_duty(0), r.signed_duty(1)
    if drive == 0.0 and steer == 0.0:
        return Outputs(coast=False, brake=True)
    return Outputs(drive_duty=drive, steer_duty=steer, coast=False)


# Edges per second the bridge never exceeds (drive, steer), together below the firmware's lossless
# rate (bench/firmware.py: ~133 k/s on one idle encoder; ~85 k/s with the link and the PWM busy).
# A faster plant builds a backlog that the next steps drain (e.g. the steering encoder's initial
# offset when the plant starts off-centre), seen by the runtime as a lag.
MAX_EDGE_RATE = (60_000.0, 20_000.0)
# A backlog of edges (the bridge was preempted and the firmware saw none for a while) drains at
# most this much faster than the plant made it: all at once, it read as an overspeed the plant
# never had (counted 2.7-4.2 m/s of a plant at 1-1.4 m/s: a spurious speed_limit trip).
CATCH_UP = 1.25


# How far ahead of the plant (in steps) the queued edges aim, at its present speeds (counts_ahead); each
# step's edges replace the rest, so the count is where the plant is (to a h^2 a / 2, 0.5 count rms) as
# long as a step comes within it (2 steps: the bridge's 5-10 ms hiccups stalled the count, 1.6 count
# rms; 5: 0.5-1, as quantisation alone).
HORIZON_STEPS = 5.0


@dataclass
class EdgeQueue:
    """How much of the plant's motion one channel's queued edges still hold, to pace new ones.

    ``backlog_us``: plant time queued at ``since_s`` (simulated), emitted at ``pace`` plant
    microseconds per simulated microsecond.
    """

    backlog_us: float = 0.0
    pace: float = 1.0
    since_s: float = 0.0

    def span_us(self, t_s: float, new_us: float) -> float:
        """Time to spread the queue plus ``new_us`` of fresh motion over: the fresh part at the
        plant's own rate, what is left of the backlog ``CATCH_UP`` times faster."""
        left = max(0.0, self.backlog_us - (t_s - self.since_s) * 1e6 * self.pace)
        span = new_us + left / CATCH_UP
        self.backlog_us, self.pace, self.since_s = left + new_us, (left + new_us) / span, t_s
        return span


class FirmwarePlant:
    """The real firmware on simavr plus the SIL device's plant, behind the firmware's pty.

    A thread steps the loop every ``step_s`` of simulated time: read both PWM pins' duty since the
    previous reading (windows end to end: every cycle the firmware drove counts), integrate the plant
    (``[device.physics] engine``'s: :class:`sim.device.actuated_robot.Plant`, jetson.motor's H-bridge +
    DC motor models and the RK4 robot of the simulation core, or the MuJoCo car) up to the end of the
    window with those outputs, and queue the encoder edges that bring the firmware's counts to where
    the plant will be at the next step (:func:`counts_ahead`), spaced over that step at the true rate.
    The battery sense and the steering potentiometer follow the plant every 20 ms; the I2C IMU's
    registers every step (the SIL device's IMU model of ``[device.imu]`` over the plant's motion: the
    firmware's 500 Hz bursts read the plant's yaw rate and accelerations, bias and noise included).
    Same handle as the SIL device's: ``.port``, ``.telemetry_port`` (Serial1, the ESP32 link, as
    a pty of its own), ``.snapshot()``, ``.stop()``.
    """

    def __init__(self, dcfg: DeviceConfig, *, step_s: float = 0.002, speed: float = 1.0,
                 build_first: bool = True, max_edge_rate: tuple[float, float] = MAX_EDGE_RATE,
                 plant: BoardPlant | None = None):
        # the plant of [device.physics] engine (sim.physics.factory), or the one given
        self.plant: BoardPlant = plant if plant is not None else make_plant(dcfg)
        self.step_us = step_s * 1e6
        self.speed = speed
        self.min_edge_period_us = tuple(1e6 / r for r in max_edge_rate)
        s = self.plant.sensors()
        self.harness = FirmwareHarness(speed=speed, battery_mv=s.battery_mv, steer_mv=_adc_mv(s.steer_sensor),
                                       uart1_pty=True, build_first=build_first)
        self.port = self.harness.port_path
        self.telemetry_port = self.harness.uart1_path
        self._emitted = [0, 0]
        self._reply_wall = time.monotonic()
        self._outputs = Outputs(coast=True)
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="firmware-plant", daemon=True)
        self.harness.go()
        self._thread.start()

    def _readings(self):
        """The PWM pins over consecutive windows of about ``step_us``, every cycle in one of them: the
        bridge's own work between two readings falls inside the next window, so the plant gets the
        duty the firmware applied all along (a ``measure`` per step would leave that work's
        milliseconds unmeasured and drive them with the last window's duty)."""
        r = self.harness.measure(self.step_us)
        self._reply_wall = time.monotonic()
        yield r
        step_s = self.step_us * 1e-6 / self.speed if self.speed > 0 else 0.0
        while True:
            if step_s > 0.0:  # paced to the wall clock: sleep out what is left of the window
                time.sleep(max(0.0, step_s - (time.monotonic() - self._reply_wall)))
            else:  # free-running: advance the window in simulated time
                self.harness.run_us(self.step_us)
            r = self.harness.pwm()
            self._reply_wall = time.monotonic()
            yield r

    def _latency_s(self) -> float:
        """Simulated time since the last reading (the bridge's work so far: its edges start that late)."""
        return (time.monotonic() - self._reply_wall) * self.speed if self.speed > 0 else 0.0

    def _run(self) -> None:
        next_sense = 0.0
        last_t = 0.0
        queues = (EdgeQueue(), EdgeQueue())
        pins = pin_map()
        readings = self._readings()
        try:
            while not self._stop.is_set():
                r = next(readings)
                t = r.cycle / F_CPU_HZ
                self._outputs = outputs_from(r)
                self.plant.advance(t, self._outputs)
                s = self.plant.sensors()
                if s.imu is not None and s.imu.samples:  # the part reads the plant's motion (its model's
                    self.harness.imu_set(s.imu.gyro_z, s.imu.accel_x, s.imu.accel_y)  # errors included)
                span_us = max((t - last_t) * 1e6, self.step_us)
                last_t = t
                # the edges start after the bridge's work and run to a horizon past the next step (a
                # late step would stall the count): the next step's edges replace the rest
                horizon_us = HORIZON_STEPS * self.step_us
                for ch, target in enumerate(counts_ahead(self.plant, horizon_us * 1e-6 + self._latency_s())):
                    n = target - self._emitted[ch]
                    if n:  # at the plant's rate, never faster than the firmware counts without loss
                        span = max(horizon_us, queues[ch].span_us(t, span_us))
                        self.harness.edges_over(ch, n, span, self.min_edge_period_us[ch])
                        self._emitted[ch] = target
                if t >= next_sense:
                    next_sense = t + 0.02
                    self.harness.adc(pins["ADC_BATTERY"], s.battery_mv * 10 // pins["BATTERY_DIVIDER_X10"])
                    self.harness.adc(pins["ADC_STEER_POT"], _adc_mv(s.steer_sensor))
        except (HarnessError, FloatingPointError, OSError) as exc:
            if not self._stop.is_set():
                self._error = exc

    # -- the SIL device's control calls, on the board --------------------------------------------

    def estop_input(self, pressed: bool) -> None:
        """Open (True) or close the board's e-stop loop."""
        self.harness.estop_input(pressed)

    def press_reset_button(self, hold_s: float = 0.05) -> None:
        """Press the reset button for ``hold_s`` (simulated time; the harness releases it)."""
        self.harness.press_reset_button(hold_s)

    def flood(self, bytes_per_s: float, seconds: float | None = None) -> None:
        """Garbage offered into the MCU's UART0 at ``bytes_per_s`` ahead of the host's bytes (which
        queue behind it in the harness's bridge, as in a USB-serial chip), for ``seconds`` (None:
        until ``flood(0)``)."""
        self.harness.flood(bytes_per_s, seconds)

    def reboot(self) -> None:
        """An external reset of the MCU (a DTR pulse, a power cycle): the e-stop latch stays (EEPROM)."""
        self.harness.reset_mcu()

    def snapshot(self) -> dict:
        """The plant's true state and the bridge outputs (keys as the SIL device's snapshot)."""
        plant = dataclasses.asdict(self.plant.snapshot())
        resets = self.harness.resets()
        snap = {"plant": plant, "outputs": dataclasses.asdict(self._outputs), "firmware": {"resets": resets},
                "resets": resets}
        if not resets:  # micros() counts the simulated CPU's cycles from its power-up, as the plant's t
            snap["mcu_time_us"] = int(plant["t"] * 1e6) & 0xFFFFFFFF
        if self._error is not None:
            snap["error"] = str(self._error)
        return snap

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.harness.close()


def counts_ahead(plant: BoardPlant, ahead_s: float) -> tuple[int, int]:
    """The encoders' counts (as wired) ``ahead_s`` from the plant's time at its present speeds: the
    edges queued now run until the next step, so they aim at where the plant will be then, not where
    it was (a real encoder has no lag; aiming at the present read as a lag of one step, 2-3 ms)."""
    travel = plant.travel + plant.v * ahead_s
    delta = plant.delta + plant.omega * ahead_s
    if plant.cfg.device.plant.steer_stop:
        delta = max(-plant.delta_max, min(plant.delta_max, delta))
    hw = plant.cfg.device.hardware
    drive = wired_count(plant.drive_enc.counts(travel) - plant.encoder_offsets[0], hw.drive_encoder)
    steer = wired_count(plant.steer_enc.counts(delta) - plant.encoder_offsets[1], hw.steer_encoder)
    return wrap_int32(drive), wrap_int32(steer)


def _adc_mv(raw: int) -> int:
    """Millivolts at an ADC input (pins.h: 10 bits of 5 V) that read ``raw``: the middle of its step as
    simavr converts (``mv * 0x3FF / ref``, floored; ``raw * ref / 1024`` read back one count low, a
    third of a degree of steering); 0xFFFF (none) -> 0."""
    return 0 if raw == 0xFFFF else int((raw + 0.5) * ADC_REF_MV / (ADC_COUNTS - 1))


CALLS = ("estop_input", "press_reset_button", "flood", "reboot")  # FirmwarePlant methods by request


def _serve(dcfg: DeviceConfig, conn, kwargs: dict) -> None:
    """Child process: a FirmwarePlant answering ``snapshot`` / ``stop`` and ``(name, args)`` calls of
    :data:`CALLS` (replies ``("ok", result)`` or ``("error", message)``) on ``conn``."""
    try:
        fp = FirmwarePlant(dcfg, **kwargs)
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("port", fp.port, fp.telemetry_port, fp.harness.proc.pid))
    try:
        while True:
            request = conn.recv()
            if request == "snapshot":
                conn.send(fp.snapshot())
            elif request == "stop":
                break
            elif isinstance(request, tuple) and request[0] in CALLS:
                try:
                    conn.send(("ok", getattr(fp, request[0])(*request[1])))
                except (HarnessError, ValueError, TypeError) as exc:
                    conn.send(("error", f"{type(exc).__name__}: {exc}"))
    except (EOFError, OSError):
        pass
    finally:
        fp.stop()
        conn.close()


class FirmwarePlantProcess:
    """A FirmwarePlant in its own process (the bridge's Python work never shares the runtime's GIL)."""

    def __init__(self, dcfg: DeviceConfig, timeout_s: float = 60.0, **kwargs):
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._lock = threading.Lock()
        self.proc = ctx.Process(target=_serve, args=(dcfg, child, kwargs), name="firmware-plant", daemon=True)
        self.proc.start()
        child.close()
        if not self._conn.poll(timeout_s):
            self.stop()
            raise HarnessError("the firmware plant did not start in time")
        try:
            reply = self._conn.recv()
        except EOFError:
            reply = ("error", f"the firmware plant process exited (code {self.proc.exitcode})")
        if reply[0] != "port":
            self.stop()
            raise HarnessError(reply[1])
        self.port, self.telemetry_port = reply[1], reply[2]
        assert self.proc.pid is not None  # started
        self.pids = (self.proc.pid, reply[3])  # the bridge, the simulated MCU

    def snapshot(self) -> dict:
        with self._lock:
            self._conn.send("snapshot")
            return self._conn.recv()

    def _call(self, name: str, *args):
        with self._lock:
            self._conn.send((name, args))
            status, result = self._conn.recv()
        if status != "ok":
            raise HarnessError(result)
        return result

    def estop_input(self, pressed: bool) -> None:
        """Open (True) or close the board's e-stop loop."""
        self._call("estop_input", bool(pressed))

    def press_reset_button(self, hold_s: float = 0.05) -> None:
        """Press the reset button for ``hold_s`` (simulated time)."""
        self._call("press_reset_button", float(hold_s))

    def flood(self, bytes_per_s: float, seconds: float | None = None) -> None:
        """Garbage offered into the MCU's UART0 (see :meth:`FirmwarePlant.flood`)."""
        self._call("flood", float(bytes_per_s), seconds)

    def reboot(self) -> None:
        """An external reset of the MCU; the e-stop latch stays (EEPROM)."""
        self._call("reboot")

    def stop(self) -> None:
        try:
            with self._lock:
                self._conn.send("stop")
        except (OSError, ValueError):
            pass
        self.proc.join(timeout=5.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
        self._conn.close()


def start_firmware_plant(dcfg: DeviceConfig, *, log=None, **kwargs):
    """``clmr sil --firmware``: the firmware on a simulated ATmega2560 in place of the SIL device, in
    its own processes, scheduled as the SIL device would be (its ``[device.scheduling]``: SCHED_FIFO
    on its CPU, if permitted) and its plant's bridge one priority below, on any CPU."""
    from jetson.realtime import try_realtime

    plant = FirmwarePlantProcess(dcfg, **kwargs)
    sched = dcfg.device.scheduling
    if sched.realtime_priority > 0 or sched.cpu >= 0:
        problems = try_realtime(sched.realtime_priority, cpu=sched.cpu, pid=plant.pids[1])
        if sched.realtime_priority > 0:
            # the bridge too (its own process, mostly asleep or blocked on the harness's answers): a
            # real motor never stops while the host is busy, but a preempted bridge froze the
            # encoders for tens of milliseconds under load (steps of 2 ms: p95 13 ms, max 0.34 s at
            # load 5; under SCHED_FIFO max 6 ms) and the motors' identification fitted the freezes
            problems += try_realtime(max(1, sched.realtime_priority - 1), pid=plant.pids[0])
        for problem in sorted(set(problems)):
            (log or (lambda m: print(m, file=sys.stderr)))(f"clmr sil: firmware plant: {problem}")
    return plant
