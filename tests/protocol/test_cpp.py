"""The generated C++ codec: host unit tests, golden vectors, bit-flip enumeration, AVR build,
and a differential test against the Python decoder on the same random streams."""

from __future__ import annotations

import math
import random
import shutil
import struct
import subprocess
from pathlib import Path

import pytest
from protocol_testlib import (
    CPP_INCLUDE,
    CPP_TOOL,
    cpp_decode,
    embedded_frame,
    load_vectors,
    message_key,
    noisy_stream,
    payload_of,
    py_decode,
    random_stream,
    vector_message,
)

from protocol.messages import MESSAGES

pytestmark = pytest.mark.timeout(120)
FRAMES = load_vectors("frames.json")
REJECTS = load_vectors("rejects.json")


def test_host_selftest(codec_tool):
    proc = subprocess.run([str(codec_tool), "selftest"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 failures" in proc.stdout


def test_cpp_encodes_the_golden_bytes(codec_tool):
    lines = "".join(f"{v['type_id']} {v['seq']} {payload_of(vector_message(v)).hex()}\n" for v in FRAMES)
    proc = subprocess.run([str(codec_tool), "encode"], input=lines, capture_output=True, text=True,
                          check=True, timeout=60)
    assert proc.stdout.split() == [v["frame"] for v in FRAMES]


def test_cpp_refuses_out_of_range_commands(codec_tool):
    lines = "2 0 1127000000\n2 0 00001127" "00\n2 0 0000000010\n"  # duty 10001, steer 10001, flag bit 4
    proc = subprocess.run([str(codec_tool), "encode"], input=lines, capture_output=True, text=True,
                          check=True, timeout=60)
    assert proc.stdout.split() == ["ERR", "ERR", "ERR"]


def test_cpp_decodes_the_golden_vectors(codec_tool):
    results = cpp_decode(codec_tool, [bytes.fromhex(v["frame"]) for v in FRAMES])
    for v, (msgs, stats) in zip(FRAMES, results, strict=True):
        assert msgs == [(v["type_id"], v["seq"], payload_of(vector_message(v)))]
        assert stats["frames"] == 1 and sum(stats.values()) == 1


def test_cpp_reject_vectors(codec_tool):
    results = cpp_decode(codec_tool, [bytes.fromhex(r["stream"]) for r in REJECTS])
    names = {s.type_id: s.name for s in MESSAGES.values()}
    for r, (msgs, stats) in zip(REJECTS, results, strict=True):
        assert [names[t] for t, _, _ in msgs] == r["messages"], r["why"]
        assert stats == r["stats"], r["why"]


@pytest.mark.parametrize("k", [1, 2])
def test_every_1_and_2_bit_corruption_of_every_golden_frame_is_rejected(codec_tool, k):
    frames = "".join(v["frame"] + "\n" for v in FRAMES)
    proc = subprocess.run([str(codec_tool), "flips", str(k)], input=frames, capture_output=True, text=True,
                          check=True, timeout=60)
    _, n_frames, tried, accepted = proc.stdout.split()
    assert int(n_frames) == len(FRAMES) and int(tried) > 3000
    assert int(accepted) == 0


def test_every_3_bit_corruption_of_the_short_frames_is_rejected(codec_tool):
    """Exhaustive over the frames up to 31 bytes (about 9 million corruptions); the long ones are
    sampled by the Hypothesis tests, and enumerated in full by `python bench/protocol.py --flips`."""
    short = [v["frame"] for v in FRAMES if len(v["frame"]) // 2 <= 31]
    proc = subprocess.run([str(codec_tool), "flips", "3"], input="\n".join(short) + "\n",
                          capture_output=True, text=True, check=True, timeout=100)
    _, n_frames, tried, accepted = proc.stdout.split()
    assert int(n_frames) == len(short) >= 10 and int(tried) > 1_000_000
    assert int(accepted) == 0


@pytest.mark.parametrize("k", [1, 2, 3])
def test_no_corruption_between_two_intact_frames_is_accepted(codec_tool, k):
    """Each golden frame with k flipped bits (its delimiter included) between an intact Ping and an
    intact Command, no other 0x00: where the suffix search runs at the end of the corrupted frame or
    of the frame it merged with, nothing but the two neighbours comes out (k = 3: the frames up to
    31 bytes, about 11 million corruptions)."""
    frames = [v["frame"] for v in FRAMES if k < 3 or len(v["frame"]) // 2 <= 31]
    proc = subprocess.run([str(codec_tool), "flips", str(k), "ctx"], input="\n".join(frames) + "\n",
                          capture_output=True, text=True, check=True, timeout=100)
    _, n_frames, tried, accepted = proc.stdout.split()
    assert int(n_frames) == len(frames) and int(tried) > 3000
    assert int(accepted) == 0


def test_no_corruption_of_a_frame_hiding_a_valid_one_is_accepted(codec_tool):
    """Every 1-, 2- and 3-bit corruption (about 16 million) of a TelemetryState frame whose last bytes
    are a whole valid Ping with the same trailer: the recovery guard refuses the Ping each time."""
    outer, _ = embedded_frame()
    for k in (1, 2, 3):
        proc = subprocess.run([str(codec_tool), "flips", str(k)], input=outer.hex() + "\n",
                              capture_output=True, text=True, check=True, timeout=100)
        _, n_frames, tried, accepted = proc.stdout.split()
        assert int(n_frames) == 1 and int(tried) == math.comb(len(outer) * 8, k)
        assert int(accepted) == 0


def test_differential_python_and_cpp_decoders_agree(codec_tool):
    """Random streams (garbage, flips, truncations, zeros), random bytes, and noisy streams where 40 %
    of the frames follow garbage or a truncated frame without a delimiter: the same messages and
    counters in Python (fed in chunks of 1-7 bytes, and whole) and C++ (byte by byte)."""
    rng = random.Random(20261213)
    streams = [random_stream(rng) for _ in range(3000)]
    streams += [bytes(rng.randrange(256) for _ in range(rng.randrange(300))) for _ in range(300)]
    noisy = [noisy_stream(rng, 20) for _ in range(300)]
    streams += [s for s, _, _ in noisy]
    results = cpp_decode(codec_tool, streams)
    accepted = rejected = 0
    for i, (stream, (cpp_msgs, cpp_stats)) in enumerate(zip(streams, results, strict=True)):
        for chunk in (1 + i % 7, 0):  # small chunks, and the whole stream in one feed()
            py_msgs, py_stats = py_decode(stream, chunk=chunk)
            assert py_msgs == cpp_msgs, f"stream {i}, chunk {chunk}: {stream.hex()}"
            assert py_stats == cpp_stats, f"stream {i}, chunk {chunk}: {stream.hex()}"
        accepted += py_stats["frames"]
        rejected += py_stats["crc_errors"] + py_stats["framing_errors"] + py_stats["bad_length"]
    assert accepted > 10_000 and rejected > 1_000  # the streams exercise both paths
    recovered = prefixed = 0
    for (_, sent, before), (msgs, _) in zip(noisy, results[-len(noisy):], strict=True):
        got = set(msgs)
        hit = [message_key(m) in got for m, k in zip(sent, before, strict=True) if "g" in k or "t" in k]
        prefixed += len(hit)
        recovered += sum(hit)
    assert recovered >= 0.95 * prefixed > 1000  # and the recovery path is exercised in both
def test_cpp_codec_is_clean_under_address_and_undefined_sanitizers(tmp_path):
    """The header under ASan + UBSan: self-test, random streams, long garbage, 1-bit flips."""
    tool = tmp_path / "codec_asan"
    subprocess.run([shutil.which("g++") or "g++", "-std=c++11", "-O1", "-g", "-fsanitize=address,undefined",
                    "-fno-sanitize-recover=all", f"-I{CPP_INCLUDE}", str(CPP_TOOL), "-o", str(tool)],
                   check=True, capture_output=True, text=True, timeout=120)
    rng = random.Random(99)
    streams = [random_stream(rng) for _ in range(500)]
    streams += [bytes(rng.randrange(256) for _ in range(rng.randrange(3000))) for _ in range(50)]
    streams += [b"\x01" * 5000, b"\xff" * 300 + b"\x00" + b"\x02\x01" * 40 + b"\x00"]
    records = b"".join(struct.pack("<I", len(x)) + x for x in streams)
    frames = "".join(v["frame"] + "\n" for v in FRAMES).encode()
    for args, data in ((["selftest"], b""), (["decode"], records), (["flips", "1"], frames)):
        proc = subprocess.run([str(tool), *args], input=data, capture_output=True, timeout=120)
        assert proc.returncode == 0, proc.stderr.decode()[-3000:]
        assert b"ERROR" not in proc.stderr and b"runtime error" not in proc.stderr


AVR_FLAGS = ["-mmcu=atmega2560", "-DF_CPU=16000000L", "-std=gnu++11", "-Os", "-fno-exceptions",
             "-fno-threadsafe-statics", "-ffunction-sections", "-fdata-sections", "-Wall", "-Wextra",
             "-Werror"]
AVR_PROGRAM = r"""
#include <avr/io.h>
#include "protocol/clmr_protocol.h"
using namespace clmr::proto;
static uint8_t out[MAX_FRAME_BYTES];
static Decoder dec;
int main() {
  uint16_t seq = 0;
  for (;;) {
    while (!(UCSR0A & (1 << RXC0))) {}
    if (dec.feed(UDR0) && dec.message().type == Command::TYPE) {
      Feedback fb;
      memset(&fb, 0, sizeof fb);
      fb.seq = seq++;
      fb.last_cmd_seq = dec.message().seq;
      fb.faults = (uint16_t)dec.stats.crc_errors;
      size_t n = encode(fb, out, sizeof out);
#define ENCODE_ONE(T, m) { T x; memset(&x, 0, sizeof x); n += encode(x, out, sizeof out); }
      CLMR_PROTOCOL_MESSAGES(ENCODE_ONE)
      for (size_t i = 0; i < n && i < sizeof out; ++i) { while (!(UCSR0A & (1 << UDRE0))) {} UDR0 = out[i]; }
    }
  }
}
"""


def test_header_builds_for_the_mega_with_avr_gcc(tmp_path):
    gxx = shutil.which("avr-g++")
    assert gxx, "avr-g++ is required: apt-get install gcc-avr avr-libc binutils-avr (see .ci/setup)"
    src = tmp_path / "main.cpp"
    src.write_text(AVR_PROGRAM)
    elf = tmp_path / "main.elf"
    subprocess.run([gxx, *AVR_FLAGS, f"-I{CPP_INCLUDE}", str(src), "-Wl,--gc-sections", "-o", str(elf)],
                   check=True, capture_output=True, text=True, timeout=120)
    symbols = subprocess.run(["avr-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    for forbidden in ("malloc", "free", "__cxa", "_Unwind", "operator new"):
        assert forbidden not in symbols, f"{forbidden} linked into the AVR build"
    size = subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    text = next(int(line.split()[1]) for line in size.splitlines() if line.startswith(".text"))
    assert text < 8192, f"codec flash use {text} B"


ARDUINO_CORE = Path("/usr/share/arduino/hardware/arduino/avr")  # Debian package arduino-core-avr


def test_header_compiles_after_arduino_h(tmp_path):
    """In a sketch Arduino.h and avr/io.h come first: no name of the header may be one of their macros."""
    assert (ARDUINO_CORE / "cores" / "arduino" / "Arduino.h").is_file(), \
        "the Arduino AVR core is required: apt-get install arduino-core-avr (see .ci/setup)"
    src = tmp_path / "sketch.cpp"
    src.write_text('#include <Arduino.h>\n#include "protocol/clmr_protocol.h"\n'
                   "using namespace clmr::proto;\n"
                   "size_t f(uint8_t* o) { Ping p; memset(&p, 0, sizeof p); return encode(p, o, 64) +\n"
                   "  Capabilities::PING_PONG + Status::ARMED + Faults::WATCHDOG + LogLevel::ERROR; }\n")
    cmd = [shutil.which("avr-g++") or "avr-g++", *AVR_FLAGS, "-DARDUINO=10819", "-DARDUINO_AVR_MEGA2560",
           "-DARDUINO_ARCH_AVR", f"-I{ARDUINO_CORE / 'cores' / 'arduino'}",
           f"-I{ARDUINO_CORE / 'variants' / 'mega'}", f"-I{CPP_INCLUDE}", "-c", str(src),
           "-o", str(tmp_path / "sketch.o")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
