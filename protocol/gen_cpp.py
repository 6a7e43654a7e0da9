"""Renders the header-only C++ codec for the Mega firmware (and host tests) from the message table.

No heap, no exceptions, no STL: fixed buffers, a byte-at-a-time Decoder with the same counters as
the Python one, and ``encode(msg, out, cap)`` into the caller's buffer. C++11, so it builds with
avr-g++ 5.4 (Arduino AVR core) and with host g++ -Wall -Wextra -Werror.
"""

from __future__ import annotations

import re
from enum import Enum

from .crc import CRC_CHECK, CRC_INIT, CRC_POLY, TRAILER_BYTES, crc16_table
from .messages import (
    HEADER_BYTES,
    MAX_FRAME_BYTES,
    MAX_RAW_BYTES,
    MESSAGES,
    PROTOCOL_VERSION,
    WIRE_TYPES,
    MessageSpec,
    enums,
)

STATS = ("frames", "crc_errors", "framing_errors", "unknown_type", "bad_length", "version_mismatch",
         "bad_value", "seq_gaps", "seq_lost")


def member_name(spec: MessageSpec) -> str:
    """Union member / snake_case name of a message: TelemetryState -> telemetry_state."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", spec.name).lower()


def _limit_checks(spec: MessageSpec) -> list[str]:
    out = []
    for f in spec.fields:
        _, _, _, tlo, thi = WIRE_TYPES[f.kind]
        if f.lo is not None and f.lo > tlo:
            out.append(f"m.{f.name} >= {_c_number(f.lo, f.kind)}")
        if f.hi is not None and f.hi < thi:
            out.append(f"m.{f.name} <= {_c_number(f.hi, f.kind)}")
    return out


def _c_number(v: float, kind: str) -> str:
    return f"{float(v)!r}f" if kind == "f32" else str(int(v))


def _struct(spec: MessageSpec) -> str:
    lines = [f"/** 0x{spec.type_id:02X} {spec.name} ({spec.direction}): {spec.doc} */",
             f"struct {spec.name} {{",
             f"  static const uint8_t TYPE = 0x{spec.type_id:02X};",
             f"  static const uint8_t PAYLOAD_BYTES = {spec.size};",
             "  uint16_t seq;  // header sequence number"]
    for f in spec.fields:
        note = "; ".join(x for x in (f.doc, f"[{f.unit}]" if f.unit else "") if x)
        ctype = WIRE_TYPES[f.kind][2]
        lines.append(f"  {ctype} {f.name};" + (f"  // {note}" if note else ""))
    lines.append("};")
    put, get, off = [], [], 0
    for f in spec.fields:
        put.append(f"  detail::put_{f.kind}(p + {off}, m.{f.name});")
        get.append(f"  m.{f.name} = detail::get_{f.kind}(p + {off});")
        off += WIRE_TYPES[f.kind][1]
    checks = _limit_checks(spec)
    valid = " &&\n         ".join(checks) if checks else "true"
    unused = "" if checks else "  (void)m;\n"
    lines += [
        f"inline void pack(const {spec.name}& m, uint8_t* p) {{", *put, "}",
        f"inline void unpack(const uint8_t* p, {spec.name}& m) {{", *get, "}",
        "/** Field ranges of the table (false: the decoder counts bad_value, encode() refuses). */",
        f"inline bool valid(const {spec.name}& m) {{", f"{unused}  return {valid};", "}",
    ]
    return "\n".join(lines)


def _enum(cls: type[Enum], ctype: str) -> str:
    doc = " ".join((cls.__doc__ or "").split())
    body = "\n".join(f"static const {ctype} {m.name} = 0x{int(m.value):X};" for m in cls)
    return f"/** {doc} */\nnamespace {cls.__name__} {{\n{body}\n}}  // namespace {cls.__name__}"


def _decode_case(spec: MessageSpec) -> str:
    m = member_name(spec)
    return (f"      case {spec.name}::TYPE:\n"
            f"        if (plen != {spec.name}::PAYLOAD_BYTES) {{ ++stats.bad_length; return false; }}\n"
            f"        unpack(p, msg_.{m});\n"
            f"        msg_.{m}.seq = seq;\n"
            f"        if (!valid(msg_.{m})) {{ ++stats.bad_value; return false; }}\n"
            f"        break;")


def render() -> str:
    specs = list(MESSAGES.values())
    type_enum = ",\n".join(f"  MSG_{member_name(s).upper()} = 0x{s.type_id:02X}" for s in specs)
    union = "\n".join(f"    {s.name} {member_name(s)};" for s in specs)
    stats = "\n".join(f"  uint32_t {name};" for name in STATS)
    max_payload = max(s.size for s in specs)
    parts = [
        HEAD.format(version=PROTOCOL_VERSION, max_frame=MAX_FRAME_BYTES, max_raw=MAX_RAW_BYTES,
                    header=HEADER_BYTES, trailer=TRAILER_BYTES, crc_init=CRC_INIT, crc_poly=CRC_POLY,
                    crc_check=CRC_CHECK, max_payload=max_payload, hello=specs[0].name,
                    crc_table=_crc_table()),
        "enum MsgType {\n" + type_enum + "\n};",
        "/** X-macro over the table: X(StructName, union_member) for every message. */\n"
        "#define CLMR_PROTOCOL_MESSAGES(X) \\\n"
        + " \\\n".join(f"  X({s.name}, {member_name(s)})" for s in specs),
        *(_enum(cls, WIRE_TYPES[kind][2]) for cls, kind in enums().items()),
        *(_struct(s) for s in specs),
        MESSAGE.format(union=union),
        ENCODE,
        DECODER.format(stats=stats, cases="\n".join(_decode_case(s) for s in specs),
                       hello_type=f"{specs[0].name}::TYPE"),
        TAIL,
    ]
    return "\n\n".join(parts) + "\n"


def _crc_table() -> str:
    """The C initialiser rows of the CRC table, 8 entries a row."""
    t = crc16_table()
    return "\n".join("    " + ", ".join(f"0x{v:04X}" for v in t[i:i + 8]) + "," for i in range(0, 256, 8))


HEAD = """\
// clmr wire protocol: header-only codec for the Mega firmware and host tests.
// GENERATED by `python -m protocol.gen` from protocol/messages.py: do not edit.
// Frame = COBS(version u8 | type u8 | seq u16 | payload) | trailer | 0x00, all little-endian;
// trailer = CRC-16/CCITT-FALSE of the COBS bytes in 3 zero-free bytes. See protocol/PROTOCOL.md.
#ifndef CLMR_PROTOCOL_H
#define CLMR_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#if defined(__AVR__)
#include <avr/pgmspace.h>
#define CLMR_PROTO_PROGMEM PROGMEM
#else
#define CLMR_PROTO_PROGMEM
#endif

namespace clmr {{
namespace proto {{

static const uint8_t PROTOCOL_VERSION = {version};
static const uint8_t MAX_FRAME_BYTES = {max_frame};    // whole frame on the wire, delimiter included
static const uint8_t MAX_PART_BYTES = {max_frame} - 1;  // COBS bytes + trailer, before the delimiter
static const uint8_t MAX_RAW_BYTES = {max_raw};      // header + payload
static const uint8_t HEADER_BYTES = {header};
static const uint8_t TRAILER_BYTES = {trailer};
static const uint8_t MAX_PAYLOAD_BYTES = {max_payload};  // largest payload in the table
static const uint16_t CRC_INIT = 0x{crc_init:04X};
static const uint16_t CRC_POLY = 0x{crc_poly:04X};
static const uint16_t CRC_CHECK = 0x{crc_check:04X};  // crc16("123456789")

static_assert(sizeof(float) == 4, "the wire floats are IEEE-754 binary32");

/** CRC-16/CCITT-FALSE lookup table (poly 0x{crc_poly:04X}, MSB first): entry i = byte i shifted through the
 *  polynomial. One copy however many files include this header (an inline function's static); in
 *  flash on the AVR (PROGMEM: 512 B of flash, no RAM). */
inline const uint16_t* crc16_table() {{
  static const uint16_t table[256] CLMR_PROTO_PROGMEM = {{
{crc_table}
  }};
  return table;
}}

/** CRC-16/CCITT-FALSE, one byte: crc' = (crc << 8) ^ table[(crc >> 8) ^ data]. */
inline uint16_t crc16_update(uint16_t crc, uint8_t data) {{
  const uint16_t* entry = crc16_table() + (uint8_t)((crc >> 8) ^ data);
#if defined(__AVR__)
  return (uint16_t)((crc << 8) ^ pgm_read_word(entry));
#else
  return (uint16_t)((crc << 8) ^ *entry);
#endif
}}

inline uint16_t crc16(const uint8_t* data, size_t n) {{
  uint16_t crc = CRC_INIT;
  for (size_t i = 0; i < n; ++i) crc = crc16_update(crc, data[i]);
  return crc;
}}

/** The CRC as 3 trailer bytes 0b11xxxxxx: bits 15..10, 9..4, then 3..0 followed by 00 (never 0x00). */
inline void put_trailer(uint8_t* p, uint16_t crc) {{
  p[0] = (uint8_t)(0xC0 | (crc >> 10));
  p[1] = (uint8_t)(0xC0 | ((crc >> 4) & 0x3F));
  p[2] = (uint8_t)(0xC0 | ((crc & 0x0F) << 2));
}}

/** The CRC carried by trailer bytes p[0..3), or -1 if they are not a well-formed trailer. */
inline int32_t get_trailer(const uint8_t* p) {{
  if ((p[0] & p[1] & p[2]) < 0xC0 || (p[2] & 0x03) != 0) return -1;
  return (int32_t)(((uint16_t)(p[0] & 0x3F) << 10) | ((uint16_t)(p[1] & 0x3F) << 4) | ((p[2] >> 2) & 0x0F));
}}

/** COBS-encode raw[0..n) into out (no delimiter); returns bytes written, 0 if cap is too small. */
inline size_t cobs_encode(const uint8_t* raw, size_t n, uint8_t* out, size_t cap) {{
  if (cap < n + n / 254 + 1) return 0;
  size_t code_at = 0, o = 1;
  uint8_t code = 1;
  bool full = false;  // the last byte closed a full 254-byte block
  for (size_t i = 0; i < n; ++i) {{
    full = false;
    if (raw[i] == 0) {{
      out[code_at] = code; code_at = o++; code = 1;
    }} else {{
      out[o++] = raw[i];
      if (++code == 0xFF) {{ out[code_at] = code; code_at = o++; code = 1; full = true; }}
    }}
  }}
  if (full) return code_at;  // data ends with a full block: no final code byte
  out[code_at] = code;
  return o;
}}

/** A frame from raw = header | payload: COBS, trailer, 0x00; returns bytes written, 0 if cap is too small. */
inline size_t frame_raw(const uint8_t* raw, size_t n, uint8_t* out, size_t cap) {{
  if (cap < TRAILER_BYTES + 1) return 0;
  const size_t e = cobs_encode(raw, n, out, cap - TRAILER_BYTES - 1);
  if (e == 0) return 0;
  put_trailer(out + e, crc16(out, e));
  out[e + TRAILER_BYTES] = 0;
  return e + TRAILER_BYTES + 1;
}}

/** Strict COBS decode of enc[0..n) (no delimiter) into out; returns the decoded length, -1 if malformed. */
inline int cobs_decode(const uint8_t* enc, size_t n, uint8_t* out, size_t cap) {{
  if (n == 0) return -1;
  size_t i = 0, o = 0;
  for (;;) {{
    uint8_t code = enc[i];
    if (code == 0) return -1;
    size_t end = i + code;
    if (end > n) return -1;
    for (size_t k = i + 1; k < end; ++k) {{
      if (enc[k] == 0 || o >= cap) return -1;
      out[o++] = enc[k];
    }}
    if (end == n) return (int)o;
    if (code != 0xFF) {{
      if (o >= cap) return -1;
      out[o++] = 0;
    }}
    i = end;
  }}
}}

namespace detail {{
inline void put_u8(uint8_t* p, uint8_t v) {{ p[0] = v; }}
inline void put_i8(uint8_t* p, int8_t v) {{ p[0] = (uint8_t)v; }}
inline void put_u16(uint8_t* p, uint16_t v) {{ p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }}
inline void put_i16(uint8_t* p, int16_t v) {{ put_u16(p, (uint16_t)v); }}
inline void put_u32(uint8_t* p, uint32_t v) {{
  p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
}}
inline void put_i32(uint8_t* p, int32_t v) {{ put_u32(p, (uint32_t)v); }}
inline void put_f32(uint8_t* p, float v) {{ uint32_t u; memcpy(&u, &v, 4); put_u32(p, u); }}
inline uint8_t get_u8(const uint8_t* p) {{ return p[0]; }}
inline int8_t get_i8(const uint8_t* p) {{ return (int8_t)p[0]; }}
inline uint16_t get_u16(const uint8_t* p) {{ return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }}
inline int16_t get_i16(const uint8_t* p) {{ return (int16_t)get_u16(p); }}
inline uint32_t get_u32(const uint8_t* p) {{
  return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}}
inline int32_t get_i32(const uint8_t* p) {{ return (int32_t)get_u32(p); }}
inline float get_f32(const uint8_t* p) {{ uint32_t u = get_u32(p); float v; memcpy(&v, &u, 4); return v; }}
}}  // namespace detail"""

MESSAGE = """\
/** One decoded message: type says which union member is valid. */
struct Message {{
  uint8_t type;  // MsgType
  uint16_t seq;
  union {{
{union}
  }};
}};"""

ENCODE = """\
/** Frame message m into out[0..cap): returns the bytes written (delimiter included), 0 if a field is
 *  out of range or cap is too small. MAX_FRAME_BYTES always suffices. */
template <typename T>
inline size_t encode(const T& m, uint8_t* out, size_t cap) {
  if (!valid(m)) return 0;
  uint8_t raw[HEADER_BYTES + T::PAYLOAD_BYTES];
  raw[0] = PROTOCOL_VERSION;
  raw[1] = T::TYPE;
  detail::put_u16(raw + 2, m.seq);
  pack(m, raw + HEADER_BYTES);
  return frame_raw(raw, sizeof raw, out, cap);
}"""

DECODER = """\
/** Counters of a Decoder: the same names and meaning as protocol.DecoderStats in Python. */
struct Stats {{
{stats}
}};

/** Streaming decoder: feed() one byte at a time; true when that byte completed a valid message,
 *  which message() then holds (and frame() its encoded bytes, e.g. to relay it verbatim). */
class Decoder {{
 public:
  Decoder() {{ memset(&stats, 0, sizeof stats); memset(&msg_, 0, sizeof msg_); reset(); }}

  /** Forget buffered bytes and sequence state (keeps the counters). */
  void reset() {{ len_ = 0; frame_len_ = 0; discarding_ = false; have_seq_ = false; last_seq_ = 0; }}

  bool feed(uint8_t b) {{
    if (b != 0) {{
      if (discarding_) return false;
      if (len_ >= MAX_PART_BYTES) {{ ++stats.framing_errors; discarding_ = true; len_ = 0; return false; }}
      buf_[len_++] = b;
      return false;
    }}
    const uint8_t n = len_;
    len_ = 0;
    if (discarding_) {{ discarding_ = false; return false; }}
    if (n == 0) return false;
    if (!process(n)) return false;
    frame_len_ = n;
    return true;
  }}

  const Message& message() const {{ return msg_; }}
  const uint8_t* frame() const {{ return buf_; }}  // valid until the next feed()
  uint8_t frameLength() const {{ return frame_len_; }}
  uint8_t peerVersion() const {{ return peer_version_; }}  // header version of the last mismatching frame

  Stats stats;

 private:
  bool process(uint8_t n) {{
    if (n < 1 + HEADER_BYTES + TRAILER_BYTES) {{ ++stats.framing_errors; return false; }}
    const uint8_t e = (uint8_t)(n - TRAILER_BYTES);
    const int32_t crc = get_trailer(buf_ + e);
    if (crc < 0 || (uint16_t)crc != crc16(buf_, e)) {{ ++stats.crc_errors; return false; }}
    uint8_t raw[MAX_RAW_BYTES];
    const int r = cobs_decode(buf_, e, raw, sizeof raw);
    if (r < (int)HEADER_BYTES) {{ ++stats.framing_errors; return false; }}
    const uint8_t body = (uint8_t)r;
    const uint8_t type = raw[1];
    const uint16_t seq = detail::get_u16(raw + 2);
    if (raw[0] != PROTOCOL_VERSION) {{
      ++stats.version_mismatch;
      peer_version_ = raw[0];
      if (type != {hello_type}) return false;
    }}
    const uint8_t plen = (uint8_t)(body - HEADER_BYTES);
    const uint8_t* p = raw + HEADER_BYTES;
    switch (type) {{
{cases}
      default:
        ++stats.unknown_type;
        return false;
    }}
    msg_.type = type;
    msg_.seq = seq;
    if (have_seq_ && type != {hello_type}) {{
      const uint16_t gap = (uint16_t)(seq - last_seq_ - 1u);
      if (gap != 0) {{
        ++stats.seq_gaps;
        if (gap < 0x8000u) stats.seq_lost += gap;
      }}
    }}
    have_seq_ = true;
    last_seq_ = seq;
    ++stats.frames;
    return true;
  }}

  uint8_t buf_[MAX_PART_BYTES];
  uint8_t len_;
  uint8_t frame_len_;
  uint8_t peer_version_ = 0;
  bool discarding_;
  bool have_seq_;
  uint16_t last_seq_;
  Message msg_;
}};"""

TAIL = """\
}  // namespace proto
}  // namespace clmr

#endif  // CLMR_PROTOCOL_H"""
