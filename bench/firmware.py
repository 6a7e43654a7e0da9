"""Firmware benchmark on the simulated ATmega2560 (simavr, 16 MHz): prints the figures of issue 5.

    python bench/firmware.py [--quick]

* flash and RAM use (avr-size), against the 25 %-of-8-KB RAM aim;
* cycles per encoder interrupt and per received Command (simulated cycle counts of the handlers,
  timed by symbol in the harness), against a Ping as the baseline frame;
* the highest encoder edge rate counted without loss (one channel, and both at once), against
  the edge rate the default robot config produces at 1 m/s and 1 rad/s of steering;
* command-to-PWM latency: from the firmware taking a Command's last byte off UART0 to the write of
  the new compare value, against one PWM period;
* the loop's receive budget: the bytes a millisecond the firmware takes of a garbage flood that
  saturates its UART (the harness's ``flood``), against the SIL device's ``[device.firmware]
  rx_bytes_per_ms``.
"""

from __future__ import annotations

import argparse
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import serial

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import protocol as P  # noqa: E402
from jetson.motor import drive_encoder, steer_encoder  # noqa: E402
from sim.device.device_config import RX_BUDGET_BYTES_PER_MS, load_device_config  # noqa: E402
from sim.device.pil_board import ELF, F_CPU_HZ, HOST_BAUD, FirmwareHarness, build, symbol_address  # noqa: E402

ENABLE = P.CommandFlags.ENABLE


class Host:
    """Minimal host end of the link for the bench (pyserial + the Python codec)."""

    def __init__(self, h: FirmwareHarness):
        self.port = serial.Serial(h.port_path, HOST_BAUD, timeout=0)
        self.dec = P.Decoder()
        self.seq = 0

    def send(self, msg_cls, **fields) -> int:
        seq = self.seq & 0xFFFF
        self.port.write(P.encode(msg_cls(seq=seq, **fields)))
        self.seq += 1
        return seq

    def wait(self, pred, timeout_s: float = 3.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for m in self.dec.feed(self.port.read(65536)):
                if pred(m):
                    return m
            time.sleep(0.001)
        raise RuntimeError("bench: no answer from the firmware")

    def acked(self, seq: int) -> P.Feedback:
        return self.wait(lambda m: isinstance(m, P.Feedback) and ((m.last_cmd_seq - seq) & 0xFFFF) < 0x8000)

    def start(self, watchdog_ms: int = 3000) -> None:
        self.send(P.Hello)
        self.wait(lambda m: isinstance(m, P.Hello))
        self.send(P.Config, watchdog_ms=watchdog_ms, feedback_period_us=10000)
        self.wait(lambda m: isinstance(m, P.ConfigAck))

    def arm(self) -> None:
        self.send(P.Command, flags=0)
        self.acked(self.send(P.Command, flags=ENABLE))

    def close(self) -> None:
        self.port.close()


def sizes() -> dict[str, int]:
    out = subprocess.run(["avr-size", "-C", "--mcu=atmega2560", str(ELF)], capture_output=True, text=True,
                         check=True).stdout
    return {"flash": int(re.search(r"Program:\s+(\d+)", out).group(1)),
            "ram": int(re.search(r"Data:\s+(\d+)", out).group(1))}


def encoder_isr_cycles(n: int) -> tuple[int, int, int, int]:
    with FirmwareHarness(speed=0, build_first=False) as h:
        h.go()
        h.run_us(20000)
        h.profile(symbol_address("__vector_5"))  # INT4 (drive A); INT5 is an alias
        h.edges(0, n, 50.0)
        h.wait_edges(timeout_s=60)
        return h.profile_result()


def frame_cycles(n: int) -> dict[str, tuple[int, int, int, int, int]]:
    """Cycles of the frame handling (Firmware::handle), of all Firmware::on_byte calls per frame
    (decode + handling), of the RX interrupt per byte, of a Feedback and of the loop's poll()."""
    out = {}
    with FirmwareHarness(speed=1.0, build_first=False) as h:
        host = Host(h)
        h.go()
        host.start()
        host.arm()
        def ping(i: int) -> None:
            host.send(P.Ping, host_time_us=i)

        def command(i: int) -> None:
            host.send(P.Command, drive_duty=(i * 37) % 10000, steer_duty=-((i * 53) % 10000), flags=ENABLE)

        handle, on_byte = "Firmware::handle(", "Firmware::on_byte("
        for name, symbol, send in (("ping", handle, ping), ("command", handle, command),
                                   ("command_bytes", on_byte, command)):
            h.profile(symbol_address(symbol))
            for i in range(n):
                send(i)
                time.sleep(0.003)
            time.sleep(0.05)
            out[name] = h.profile_result()
        h.profile(symbol_address("__vector_25"))  # USART0 RX: one byte into the ring
        for _ in range(n):
            host.send(P.Command, drive_duty=1000, flags=ENABLE)
            time.sleep(0.003)
        time.sleep(0.05)
        out["rx_byte"] = h.profile_result()
        h.profile(symbol_address("Firmware::send_feedback("))
        time.sleep(0.3)
        out["feedback"] = h.profile_result()
        h.profile(symbol_address("Firmware::poll("))
        time.sleep(0.3)
        out["poll"] = h.profile_result()
        host.close()
    return out


def lossless(h: FirmwareHarness, host: Host, period_us: float, n: int, both: bool) -> bool:
    before = host.wait(lambda m: isinstance(m, P.Feedback))
    h.edges(0, n, period_us)
    if both:
        h.edges(1, -n, period_us)
    h.wait_edges(timeout_s=120)
    host.wait(lambda m: isinstance(m, P.Feedback))
    fb = host.wait(lambda m: isinstance(m, P.Feedback))
    ok = fb.drive_count - before.drive_count == n and not fb.faults & P.Faults.DRIVE_ENCODER
    if both:
        ok = ok and fb.steer_count - before.steer_count == -n and not fb.faults & P.Faults.STEER_ENCODER
    return ok


def max_edge_rate(n: int, both: bool) -> float:
    """Highest edges/s (per channel) counted exactly, scanning periods downwards."""
    best = 0.0
    with FirmwareHarness(speed=1.0, build_first=False) as h:
        host = Host(h)
        h.go()
        host.start()
        for cycles in (320, 240, 200, 160, 140, 120, 110, 100, 90, 80, 72, 64, 56, 48):
            period_us = cycles / 16.0
            host.send(P.Hello)  # clears latched encoder faults between steps
            host.wait(lambda m: isinstance(m, P.Hello))
            if not lossless(h, host, period_us, n, both):
                break
            best = 1e6 / period_us
        host.close()
    return best


def command_latency(n: int) -> list[float]:
    """Microseconds from the Command's delimiter leaving UART0 to the new OCR4A value."""
    lat = []
    with FirmwareHarness(speed=1.0, build_first=False) as h:
        host = Host(h)
        h.go()
        host.start()
        host.arm()
        for i in range(n):
            seq = host.send(P.Command, drive_duty=2000 + 37 * (i % 100), flags=ENABLE)
            host.acked(seq)
            rx = h.last_rx_delimiter_cycle()
            out = h.last_output_write_cycle()
            lat.append((out - rx) * 1e6 / F_CPU_HZ)
        host.close()
    return lat


def rx_budget(bytes_per_s: float, window_s: float) -> tuple[float, float]:
    """(B/ms into the UART's interrupt, B/ms the loop took) under a garbage flood at ``bytes_per_s``:
    the interrupt's count less the overruns, between two Feedback ``window_s`` apart (shorter than
    the u16 overrun counter's wrap)."""
    with FirmwareHarness(speed=1.0, build_first=False) as h:
        host = Host(h)
        h.go()
        host.start()
        h.flood(bytes_per_s)
        h.run_us(20_000)
        rows = []
        for _ in range(2):
            host.dec.feed(host.port.read(1 << 20))
            fb = host.wait(lambda m: isinstance(m, P.Feedback))
            rows.append((fb.rx_overruns, int(h.ctl("rx")[2]), h.time_us()))
            time.sleep(window_s)
        h.flood(0)
        host.close()
    (ov0, isr0, t0), (ov1, isr1, t1) = rows
    ms = (t1 - t0) / 1000
    return (isr1 - isr0) / ms, ((isr1 - isr0) - ((ov1 - ov0) & 0xFFFF)) / ms


def fmt(stats: tuple[int, int, int, int, int]) -> str:
    n, lo, med, hi, _ = stats
    return f"median {med} (min {lo}, max {hi}, n = {n})"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples")
    args = ap.parse_args(argv)
    k = 1 if args.quick else 4
    build()
    s = sizes()
    print("== Mega 2560 firmware (simulated ATmega2560 at 16 MHz, simavr) ==")
    print(f"flash: {s['flash']} B of 253952 B ({100 * s['flash'] / 253952:.1f} %)")
    print(f"RAM (static): {s['ram']} B of 8192 B ({100 * s['ram'] / 8192:.1f} %; aim <= 25 %, "
          f"ratio to the aim {s['ram'] / 2048:.2f})")

    isr = encoder_isr_cycles(500 * k)
    print(f"encoder interrupt (INT4 handler, entry to reti): {fmt(isr)} cycles "
          f"(+ ~8 for vectoring: {(isr[2] + 8) / 16:.1f} us)")
    fr = frame_cycles(50 * k)
    print(f"Command handling (state machine + outputs, after decoding): {fmt(fr['command'])} cycles")
    ratio = fr["command"][2] / fr["ping"][2]
    print(f"  baseline Ping frame: {fmt(fr['ping'])} cycles; Command / Ping = {ratio:.2f}")
    wire = len(P.encode(P.Command(drive_duty=1, flags=1)))
    n_bytes = fr["command_bytes"]
    decode = n_bytes[4] / max(1, n_bytes[0] // wire)
    print(f"  all Firmware::on_byte calls of one Command ({wire} bytes: framing, CRC, decode, handling, "
          f"interrupts meanwhile): {decode:.0f} cycles")
    print(f"  UART0 RX interrupt: {fmt(fr['rx_byte'])} cycles per byte, x {wire} bytes per Command = "
          f"{fr['rx_byte'][2] * wire} cycles")
    total = decode + fr["rx_byte"][2] * wire
    print(f"  per received Command in all: {decode:.0f} to {total:.0f} cycles = {decode / 16:.0f} to "
          f"{total / 16:.0f} us (on_byte's total already holds the RX interrupts that ran inside it)")
    print(f"Feedback (sample + encode + queue): {fmt(fr['feedback'])} cycles")
    print(f"main-loop poll(): {fmt(fr['poll'])} cycles")

    cfg = load_device_config(None)
    need_drive = drive_encoder(cfg.motors, cfg.encoders).counts_per_unit * 1.0  # 1 m/s
    need_steer = steer_encoder(cfg.motors, cfg.encoders).counts_per_unit * 1.0  # 1 rad/s
    one = max_edge_rate(1000 * k, both=False)
    two = max_edge_rate(1000 * k, both=True)
    print(f"highest edge rate counted without loss: {one / 1000:.1f} k edges/s on one encoder, "
          f"{two / 1000:.1f} k edges/s on each of both at once")
    print(f"  needed at 1 m/s and 1 rad/s with the default [encoders]/[motors]: "
          f"drive {need_drive / 1000:.1f} k/s, steer {need_steer / 1000:.1f} k/s; "
          f"margin (one encoder / drive need) {one / need_drive:.2f}")

    lat = command_latency(30 * k)
    med = statistics.median(lat)
    print(f"command-to-PWM latency (delimiter off UART0 -> OCR4A written): median {med:.1f} us "
          f"(min {min(lat):.1f}, max {max(lat):.1f}, n = {len(lat)}); the duty takes effect at the next "
          f"PWM period (<= 50 us at 20 kHz); ratio to one period {med / 50:.2f}")

    for rate in (100_000, 200_000):
        into, took = rx_budget(rate, 0.3)
        print(f"receive budget under {rate // 1000} kB/s of garbage: {into:.1f} B/ms into the UART "
              f"interrupt, the loop took {took:.1f} B/ms (the rest overran its ring); the SIL device's "
              f"rx_bytes_per_ms {RX_BUDGET_BYTES_PER_MS:g}, ratio {took / RX_BUDGET_BYTES_PER_MS:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
