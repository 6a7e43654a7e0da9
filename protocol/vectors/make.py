"""Writes the golden vectors ``protocol/vectors/*.json`` (message -> exact bytes on the wire).

    python -m protocol.vectors.make

The vectors are committed and checked by the Python, C++ and MicroPython tests; regenerate them
only for a deliberate protocol change (and bump PROTOCOL_VERSION when a layout changes), then
review the diff byte by byte.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import protocol as P

from .. import cobs
from ..crc import CRC_INIT, crc16, trailer

HERE = Path(__file__).resolve().parent


def f32(x: float) -> float:
    """x rounded to binary32 (what the receiver decodes)."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def examples() -> list:
    """One realistic message of each type, then edge values."""
    return [
        P.Hello(seq=0, protocol_version=P.PROTOCOL_VERSION,
                fw_major=1, fw_minor=2, fw_patch=3, build_id=0x5EED1234,
                capabilities=int(P.Capabilities.BATTERY_SENSE | P.Capabilities.TELEMETRY_RELAY
                                 | P.Capabilities.PING_PONG | P.Capabilities.IMU)),
        P.Command(seq=513, drive_duty=2500, steer_duty=-1200, flags=int(P.CommandFlags.ENABLE)),
        P.Feedback(seq=1027, mcu_time_us=12_345_678, drive_count=-4096, steer_count=130, last_cmd_seq=513,
                   battery_mv=11_870, steer_sensor=0xFFFF, status=int(P.Status.ARMED | P.Status.CONFIGURED
                                                                       | P.Status.HOST_SEEN), faults=0,
                   rx_errors=3, rx_overruns=1, gyro_z=-1310, accel_x=412, accel_y=-8190, imu_samples=5),
        P.Config(seq=2, watchdog_ms=100, feedback_period_us=10_000, pwm_hz=20_000, drive_cpr=2048,
                 steer_cpr=1024, telemetry_relay=1),
        P.ConfigAck(seq=3, watchdog_ms=100, feedback_period_us=10_000, pwm_hz=20_000, drive_cpr=2048,
                    steer_cpr=1024, telemetry_relay=1, result=int(P.ConfigResult.OK)),
        P.TelemetryState(seq=514, sample=1500, t_ms=15_000, x=f32(1.25), y=f32(-0.5), theta=f32(0.7853982),
                         v=f32(0.8), omega=f32(-0.05), delta=f32(0.1), x_r=f32(1.3), y_r=f32(-0.48),
                         v_r=f32(0.8), omega_r=f32(0.0), duty_drive=37, duty_steer=-12),
        P.TelemetryControl(seq=515, sample=1500, e_v=f32(0.012), e_omega=f32(-0.003), torque_drive=f32(0.42),
                           torque_steer=f32(-0.07), k1_v=f32(2.5), k1_omega=f32(1.75), k2_v=f32(0.6),
                           k2_omega=f32(0.4), eps_hat=f32(0.05), period_error_us=-35, compute_us=412,
                           deadline_misses=0, battery_mv=11_870, status=int(P.Status.ARMED), faults=0,
                           mode=int(P.RunMode.ARMED), reason=int(P.StopReason.NONE)),
        P.Ping(seq=516, host_time_us=987_654_321),
        P.Pong(seq=1028, host_time_us=987_654_321, mcu_time_us=12_350_000),
        P.Fault(seq=1029, code=int(P.FaultCode.WATCHDOG), detail=100_250, mcu_time_us=12_400_000),
        P.Log(seq=1030, level=int(P.LogLevel.INFO), code=int(P.LogCode.BOOT), arg=2),
        # edge values: extremes of each wire type, wrapping seq, zero-heavy payloads
        P.Command(seq=0xFFFF, drive_duty=-10000, steer_duty=10000,
                  flags=int(P.CommandFlags.ENABLE | P.CommandFlags.BRAKE | P.CommandFlags.ESTOP)),
        P.Command(seq=0, drive_duty=0, steer_duty=0, flags=0),
        P.Command(seq=7, drive_duty=0, steer_duty=0, flags=int(P.CommandFlags.RESET)),
        P.Feedback(seq=0xFFFF, mcu_time_us=0xFFFFFFFF, drive_count=-0x80000000, steer_count=0x7FFFFFFF,
                   last_cmd_seq=0xFFFF, battery_mv=0xFFFF, steer_sensor=0, status=0xFFFF,
                   faults=int(P.Faults.WATCHDOG | P.Faults.RX_FRAME | P.Faults.IMU), rx_errors=0xFFFF,
                   rx_overruns=0,
                   gyro_z=-0x8000, accel_x=0x7FFF, accel_y=0, imu_samples=0xFF),
        P.TelemetryState(seq=1, sample=0xFFFFFFFF, t_ms=0, x=f32(3.4e38), y=f32(-1e-30),
                         theta=float("inf"), v=float("-inf"), omega=0.0, delta=-0.0, x_r=f32(1e-45),
                         y_r=1.0, v_r=-2.0, omega_r=0.5, duty_drive=-100, duty_steer=100),
        P.Log(seq=7, level=int(P.LogLevel.ERROR), code=0xFFFF, arg=-0x80000000),
    ]


def _float(v: float):
    return {float("inf"): "inf", float("-inf"): "-inf"}.get(v, v)


def frames() -> list[dict]:
    out = []
    for msg in examples():
        spec = P.spec_of(msg)
        values = {f.name: _float(getattr(msg, f.name)) for f in spec.fields}
        out.append({"type": spec.name, "type_id": spec.type_id, "seq": msg.seq, "fields": values,
                    "frame": P.encode(msg).hex()})
    return out


def _raw_frame(body: bytes) -> bytes:
    """A frame around any header | payload bytes (valid COBS and CRC)."""
    enc = cobs.encode(body)
    return enc + trailer(crc16(enc)) + b"\x00"


def embedded_frame() -> tuple[bytes, bytes]:
    """(outer, inner): a TelemetryState frame whose last bytes are a whole Ping frame (its COBS bytes
    and trailer), built so that both CRCs agree: any corruption of the outer frame's first bytes
    leaves a valid Ping at its end, which only the recovery guard keeps from being accepted."""
    # host_time's last bytes end the outer payload, as its duties: 0xAB, 0x19 are -85 % and 25 %, in range
    inner = P.encode(P.Ping(seq=0x3456, host_time_us=0x19ABCDEF))[:-1]
    spec = P.spec_of(P.TelemetryState())
    tail = inner[:-3]  # the Ping's COBS bytes end the outer payload (zero-free: copied verbatim)
    # the byte before the Ping has more than GUARD_FLIPS (3) bits set: no corruption the guard is for
    # turns it into a delimiter (a Ping after a delimiter is a frame of its own, rightly accepted)
    filler = bytes(range(0x11, 0x11 + spec.size - 9 - len(tail))) + b"\x7f"
    header = struct.pack("<BBH", P.PROTOCOL_VERSION, spec.type_id, 7)
    names = [f.name for f in spec.fields]
    for sample in range(1, 1 << 22):
        payload = struct.pack("<II", sample, 15000) + filler + tail
        body = cobs.encode(header + payload)
        if crc16(body[:-len(tail)]) == CRC_INIT:  # then the outer CRC is the Ping's
            values = dict(zip(names, struct.unpack(spec.fmt, payload)))
            outer = P.encode(spec.cls(seq=7, **values))
            assert outer[:-1].endswith(inner), "the outer frame must end with the inner one"
            return outer, inner + b"\x00"
    raise AssertionError("no sample value found")


def rejects() -> list[dict]:
    """Streams that must be rejected (or partly recovered), with the counters they must produce."""
    ping = P.encode(P.Ping(seq=1, host_time_us=0x01020304))
    flipped = bytearray(ping)
    flipped[6] ^= 0x10
    bad_trailer = bytearray(ping)
    bad_trailer[-2] &= 0x7F
    bad_cobs = b"\x09\x01\x02\x03\x04\x05"
    cmd = P.encode(P.Command(seq=2, drive_duty=-1234, steer_duty=4321, flags=int(P.CommandFlags.ENABLE)))
    hidden, _ = embedded_frame()
    v = P.PROTOCOL_VERSION
    ping_t, cmd_t, hello_t = P.Ping.TYPE_ID, P.Command.TYPE_ID, P.Hello.TYPE_ID  # type: ignore[attr-defined]
    state = P.spec_of(P.TelemetryState)
    state_t = state.type_id
    hidden_flipped = bytearray(hidden)
    hidden_flipped[9] ^= 0x04
    cases = [
        ("crc error: one payload bit flipped", bytes(flipped)),
        ("crc error: malformed trailer (a top bit cleared)", bytes(bad_trailer)),
        ("framing: valid CRC over malformed COBS (code 0x09 runs past the end)",
         bad_cobs + trailer(crc16(bad_cobs)) + b"\x00"),
        ("framing: too short for a frame", b"\x09\x01\x02\x00"),
        ("framing: shorter than header + trailer", _raw_frame(bytes((v, ping_t, 0)))),
        ("framing: over-long run without delimiter", b"\x55" * 100 + b"\x00"),
        ("unknown type 0x7F", _raw_frame(bytes((v, 0x7F, 0, 0)))),
        ("bad length: Ping with 3 payload bytes", _raw_frame(bytes((v, ping_t, 0, 0, 1, 2, 3)))),
        ("version mismatch: Ping of version 2", _raw_frame(bytes((2, ping_t, 0, 0, 1, 2, 3, 4)))),
        ("version mismatch: Hello of version 2 is still delivered",
         _raw_frame(bytes((2, hello_t, 0, 0)) + struct.pack("<BBBBII", 2, 9, 0, 0, 1, 0))),
        ("bad value: Command drive_duty 10001", _raw_frame(struct.pack("<BBHhhB", v, cmd_t, 0, 10001, 0, 1))),
        ("bad value: Command with undefined flag bit 4",
         _raw_frame(struct.pack("<BBHhhB", v, cmd_t, 0, 0, 0, 16))),
        ("bad value: TelemetryState duty_steer -101",
         _raw_frame(struct.pack("<BBH", v, state_t, 0) + bytes(state.size - 1) + struct.pack("<b", -101))),
        ("garbage then a frame: the frame after the next delimiter is recovered",
         b"\x13\x37\xfe\x00" + ping),
        ("truncated frame then a whole one", ping[:5] + b"\x00" + ping),
        ("recovery: garbage without a delimiter, then a frame: one framing error, the frame",
         b"\x13\x37\xfe\x55" + cmd),
        ("recovery: a truncated frame without its delimiter, then a whole one", ping[:7] + cmd),
        ("recovery: a frame whose delimiter is lost, then a whole one", cmd[:-1] + ping),
        ("recovery: over-long garbage, then a frame without a delimiter", b"\x55" * 100 + cmd),
        ("recovery guard: a frame hiding a valid Ping at its end, one bit flipped: rejected",
         bytes(hidden_flipped)),
        ("empty frames (repeated delimiters) are ignored", b"\x00\x00" + ping + b"\x00"),
        ("sequence gap: seq 1 then 5", ping + P.encode(P.Ping(seq=5, host_time_us=0))),
        ("sequence backwards: seq 5 then 1", P.encode(P.Ping(seq=5, host_time_us=0)) + ping),
    ]
    out = []
    for why, stream in cases:
        dec = P.Decoder()
        msgs = dec.feed(stream)
        out.append({"why": why, "stream": stream.hex(), "messages": [P.spec_of(m).name for m in msgs],
                    "stats": dec.stats.as_dict()})
    return out


def write() -> None:
    for name, data in (("frames.json", frames()), ("rejects.json", rejects())):
        (HERE / name).write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
        print(f"wrote protocol/vectors/{name} ({len(data)} vectors)")


if __name__ == "__main__":
    write()
