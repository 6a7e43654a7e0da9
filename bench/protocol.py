"""Benchmark of the wire protocol codec; prints its figures (medians of repeated runs).

    python bench/protocol.py          # speed vs pySerialTransfer, bytes on the wire, CRC/COBS libraries,
                                      # frames recovered after garbage and truncated frames
    python bench/protocol.py --flips  # also: every 1-, 2- and 3-bit corruption of every golden frame and
                                      # of a frame hiding a valid one at its end (C++)

Every ratio is against a baseline measured in the same process, on the same payloads.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import protocol  # noqa: E402
from protocol import cobs as own_cobs  # noqa: E402
from protocol.crc import CRC_INIT, CRC_POLY, crc16  # noqa: E402
from protocol.messages import spec_of  # noqa: E402
from protocol.vectors.make import embedded_frame  # noqa: E402
from tests.protocol.protocol_testlib import delivered_in_order, noisy_stream, recovered_share  # noqa: E402

N_FRAMES = 2000
REPEATS = 15


def paired_rates(fn_a, fn_b, ops: int, repeats: int = REPEATS) -> tuple[float, float, float]:
    """Rates of ``fn_a`` and ``fn_b`` measured alternately (so both see the same machine load):
    median ops/s of each, and the median of the per-pair ratios a/b."""
    fn_a()
    fn_b()
    ta, tb = [], []
    for _ in range(repeats):
        for fn, acc in ((fn_a, ta), (fn_b, tb)):
            t0 = time.perf_counter()
            fn()
            acc.append(time.perf_counter() - t0)
    ratio = statistics.median(b / a for a, b in zip(ta, tb, strict=True))
    return ops / statistics.median(ta), ops / statistics.median(tb), ratio


def median_rate(fn, ops: int, repeats: int = REPEATS) -> float:
    """Operations per second: ``ops`` divided by the median wall time of ``fn()`` over ``repeats`` runs."""
    fn()  # warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return ops / statistics.median(times)


# ---------------------------------------------------------------- pySerialTransfer baseline

class MemoryPort:
    """In-memory stand-in for the pyserial port inside pySerialTransfer (bench only): written bytes
    are appended, reads pop from the front, so the codec is measured without OS I/O."""

    def __init__(self, data: bytes = b"") -> None:
        self.buf = bytearray(data)
        self.pos = 0
        self.is_open = True

    @property
    def in_waiting(self) -> int:
        return len(self.buf) - self.pos

    def read(self, n: int = 1) -> bytes:
        out = bytes(self.buf[self.pos:self.pos + n])
        self.pos += len(out)
        return out

    def write(self, data) -> int:
        self.buf += data
        return len(data)

    def open(self) -> None:
        pass


def make_transfer(data: bytes = b""):
    from pySerialTransfer.pySerialTransfer import SerialTransfer

    st = SerialTransfer("bench", restrict_ports=False, debug=False)
    st.connection = MemoryPort(data)
    return st


def pst_encode(st, payload: bytes, packet_id: int) -> None:
    st.tx_struct_obj(payload)
    st.send(len(payload), packet_id=packet_id)


def pst_frames(payload: bytes, packet_id: int, n: int) -> bytes:
    st = make_transfer()
    for _ in range(n):
        pst_encode(st, payload, packet_id)
    return bytes(st.connection.buf)


def pst_decode_all(stream: bytes, fmt: str) -> int:
    """Parse every packet of ``stream`` with pySerialTransfer and unpack its fields; returns the count."""
    st = make_transfer(stream)
    got = 0
    unpack = struct.Struct(fmt).unpack
    while st.connection.in_waiting:
        n = st.available()
        if n:
            unpack(bytes(st.rx_buff[:n]))
            got += 1
    return got


# ---------------------------------------------------------------- the measurements

def sample_messages():
    return {
        "COMMAND": protocol.Command(seq=513, drive_duty=2500, steer_duty=-1200, flags=1),
        "FEEDBACK": protocol.Feedback(seq=1027, mcu_time_us=12_345_678, drive_count=-4096, steer_count=130,
                                      last_cmd_seq=513, battery_mv=11_870, steer_sensor=0xFFFF,
                                      status=0x31, faults=0),
    }


def codec_rows() -> list[tuple]:
    rows = []
    for name, msg in sample_messages().items():
        spec = spec_of(msg)
        payload = protocol.encode_payload(msg)
        frame = protocol.encode(msg)
        stream = frame * N_FRAMES
        pst_stream = pst_frames(payload, spec.type_id, N_FRAMES)
        assert len(protocol.Decoder().feed(stream)) == N_FRAMES
        assert pst_decode_all(pst_stream, spec.fmt) == N_FRAMES

        st = make_transfer()

        def enc_pst(st=st, p=payload, t=spec.type_id):
            st.connection.buf.clear()
            for _ in range(N_FRAMES):
                pst_encode(st, p, t)

        def dec_own_frame(s=stream, k=spec.wire_bytes):
            dec = protocol.Decoder()
            for i in range(0, len(s), k):
                dec.feed(s[i:i + k])

        enc_own, enc_base, enc_x = paired_rates(
            lambda m=msg: [protocol.encode(m) for _ in range(N_FRAMES)], enc_pst, N_FRAMES)
        dec_own, dec_base, dec_x = paired_rates(
            lambda s=stream: protocol.Decoder().feed(s),
            lambda s=pst_stream, f=spec.fmt: pst_decode_all(s, f), N_FRAMES)
        dec_frame, _, dec_frame_x = paired_rates(
            dec_own_frame, lambda s=pst_stream, f=spec.fmt: pst_decode_all(s, f), N_FRAMES)
        saved = own_cobs.decode_raw, own_cobs.DECODE_ERRORS
        own_cobs.decode_raw, own_cobs.DECODE_ERRORS = own_cobs.decode_py, (own_cobs.CobsError,)
        try:  # the same without the cobs C extension (a Jetson without the package)
            dec_pure, _, dec_pure_x = paired_rates(
                lambda s=stream: protocol.Decoder().feed(s),
                lambda s=pst_stream, f=spec.fmt: pst_decode_all(s, f), N_FRAMES)
        finally:
            own_cobs.decode_raw, own_cobs.DECODE_ERRORS = saved
        rows.append((name, len(payload), len(frame), len(pst_stream) // N_FRAMES,
                     enc_own, enc_base, enc_x, dec_own, dec_frame, dec_base, dec_x, dec_frame_x,
                     dec_pure, dec_pure_x))
    return rows


def crc_table_py(data: bytes, _t=[]) -> int:  # noqa: B006 - lazily built table
    if not _t:
        for i in range(256):
            c = i << 8
            for _ in range(8):
                c = ((c << 1) ^ CRC_POLY) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
            _t.append(c)
    crc = CRC_INIT
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _t[(crc >> 8) ^ b]
    return crc


def library_rows() -> list[tuple]:
    import crc as crc_pkg
    from cobs import cobs as pypi_cobs

    raw = protocol.encode_payload(protocol.TelemetryControl(sample=7, e_v=0.25, battery_mv=11870))
    raw = bytes([1, 7, 3, 2]) + raw  # header + the largest payload (56 B)
    enc = own_cobs.encode(raw)
    calc = crc_pkg.Calculator(crc_pkg.Crc16.IBM_3740, optimized=True)  # = CRC-16/CCITT-FALSE
    assert calc.checksum(enc) == crc16(enc) == crc_table_py(enc)
    assert pypi_cobs.encode(raw) == enc and pypi_cobs.decode(enc) == raw == own_cobs.decode(enc)
    n = 20000
    cases = [
        ("CRC-16 of 57 B", "binascii.crc_hqx (stdlib, C)", crc16, enc),
        ("", "crc 7 package (pure Python, table)", calc.checksum, enc),
        ("", "own pure-Python table", crc_table_py, enc),
        ("COBS encode 60 B", "own pure Python (encode_py)", own_cobs.encode_py, raw),
        ("", "cobs package (C extension)", pypi_cobs.encode, raw),
        ("COBS decode 61 B", "own pure Python (decode_py)", own_cobs.decode_py, enc),
        ("", "cobs package (C extension)", pypi_cobs.decode, enc),
    ]
    return [(what, impl, median_rate(lambda f=fn, x=arg: [f(x) for _ in range(n)], n))
            for what, impl, fn, arg in cases]


def recovery_report(n: int = 20_000) -> None:
    """The share of intact frames that come out of a noisy stream, and its decode speed."""
    import random

    stream, sent, before = noisy_stream(random.Random(10), n)
    clean = b"".join(protocol.encode(m) for m in sent)
    got = protocol.Decoder().feed(stream)
    hit, total = recovered_share(sent, before, got)
    ok = delivered_in_order(got, sent)
    noisy_rate, clean_rate, _ = paired_rates(lambda: protocol.Decoder().feed(stream),
                                                 lambda: protocol.Decoder().feed(clean), n, repeats=7)
    print(f"\nRecovery: {n} intact frames of random types and values, {total / n:.0%} of them after garbage "
          f"(1-40 B) or a truncated frame without a delimiter, a 1-3 bit corrupted frame before 10 %")
    print(f"  intact frames out: {len(got) / n:.2%} of all, {hit / total:.2%} of those after garbage or "
          f"truncation; accepted but not sent intact: {'none' if ok else 'SOME'}")
    print(f"  decode: {noisy_rate:,.0f} intact frames/s through the noisy stream, {clean_rate:,.0f} frames/s "
          f"clean (the same frames alone); noisy / clean = {noisy_rate / clean_rate:.2f}")


def flips_report() -> None:
    gxx = shutil.which("g++")
    if gxx is None:
        raise SystemExit("--flips needs g++")
    import json

    frames = [v["frame"] for v in json.loads((REPO / "protocol/vectors/frames.json").read_text())]
    hidden = embedded_frame()[0].hex()
    with tempfile.TemporaryDirectory() as tmp:
        tool = Path(tmp) / "codec_tool"
        subprocess.run([gxx, "-std=c++11", "-O2", f"-I{REPO / 'arduino/clmr_firmware/src'}",
                        str(REPO / "tests/protocol/cpp/codec_tool.cpp"), "-o", str(tool)], check=True)
        print("\nEvery k-bit corruption of the golden frames (one frame + 0x00 each, fresh C++ Decoder):")
        for k in (1, 2, 3):
            t0 = time.perf_counter()
            out = subprocess.run([str(tool), "flips", str(k)], input="\n".join(frames) + "\n",
                                 capture_output=True, text=True, check=True).stdout.split()
            print(f"  k={k}: {int(out[2]):>11,} corruptions of {out[1]} frames, accepted {out[3]}"
                  f"  ({time.perf_counter() - t0:.1f} s)")
        print("The same between an intact Ping and an intact Command (no extra 0x00):")
        for k in (1, 2, 3):
            out = subprocess.run([str(tool), "flips", str(k), "ctx"], input="\n".join(frames) + "\n",
                                 capture_output=True, text=True, check=True).stdout.split()
            print(f"  k={k}: {int(out[2]):>11,} corruptions of {out[1]} frames, accepted {out[3]}")
        print("Every k-bit corruption of a TelemetryState frame hiding a valid Ping at its end:")
        for k in (1, 2, 3):
            out = subprocess.run([str(tool), "flips", str(k)], input=hidden + "\n",
                                 capture_output=True, text=True, check=True).stdout.split()
            print(f"  k={k}: {int(out[2]):>11,} corruptions, accepted {out[3]}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--flips", action="store_true", help="enumerate all 1-3 bit corruptions (about 20 s)")
    args = parser.parse_args()
    print(f"Python {sys.version.split()[0]}; {N_FRAMES} frames per run, median of {REPEATS} runs; "
          f"COBS by {'the cobs C extension' if own_cobs.ACCELERATED else 'pure Python'}\n")
    print("Codec speed, frames/s (clmr = protocol.encode / Decoder.feed; baseline = pySerialTransfer "
          "tx_struct_obj+send / available+unpack on the same payload, in-memory port)")
    hdr = (f"{'message':<9} {'payload':>7} {'wire clmr':>9} {'wire PST':>8} {'enc clmr':>10} {'enc PST':>9} "
           f"{'enc x':>6} {'dec clmr':>10} {'dec/frame':>10} {'dec PST':>9} {'dec x':>6} {'dec/frame x':>11} "
           f"{'dec pure':>9} {'pure x':>6}")
    print(hdr)
    for (name, pay, wire_own, wire_pst, e_own, e_pst, e_x, d_own, d_frame, d_pst, d_x, df_x,
         d_pure, dp_x) in codec_rows():
        print(f"{name:<9} {pay:>6}B {wire_own:>8}B {wire_pst:>7}B {e_own:>10,.0f} {e_pst:>9,.0f} "
              f"{e_x:>5.1f}x {d_own:>10,.0f} {d_frame:>10,.0f} {d_pst:>9,.0f} {d_x:>5.1f}x {df_x:>10.1f}x "
              f"{d_pure:>9,.0f} {dp_x:>5.1f}x")
    print("  dec clmr: whole buffer per feed(); dec/frame: one feed() per frame; dec pure: whole buffer,")
    print("  pure-Python COBS (no cobs package);")
    print("  x = median over alternating runs of (clmr rate / pySerialTransfer rate)")
    print("  wire: clmr = payload + 4 header (version, type, seq) + 1 COBS + 3 CRC-16 trailer + 1 delimiter;")
    print("        pySerialTransfer = payload + start, id, overhead, length, CRC-8, stop (no version or seq)")
    print("\nCRC and COBS implementations, operations/s")
    base = {}
    for what, impl, rate in library_rows():
        key = what or base.get("last")
        base.setdefault(key, rate)
        base["last"] = key
        print(f"  {what:<18} {impl:<36} {rate:>12,.0f}  {rate / base[key]:>5.2f}x")
    recovery_report()
    if args.flips:
        flips_report()
    return 0


if __name__ == "__main__":
    sys.exit(main())
