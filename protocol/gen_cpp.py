"""Renders the header-only C++ codec for the Mega firmware (and host tests) from the message table.

No heap, no exceptions, no STL: fixed buffers, a byte-at-a-time Decoder with the same counters as
the Python one, and ``encode(msg, out, cap)`` into the caller's buffer. C++11, so it builds with
avr-g++ 5.4 (Arduino AVR core) and with host g++ -Wall -Wextra -Werror.
"""

from __future__ import annotations

import re
from enum import Enum

from .codec import CANDIDATES, GUARD_FLIPS, HISTORY_BYTES
from .crc import CRC_CHECK, CRC_INIT, CRC_POLY, TRAILER_BYTES, crc16_table
from .messages import (
    CONSTANTS,
    DUTY_FULL_SCALE,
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
            f"        if (plen != {spec.name}::PAYLOAD_BYTES) return R_BAD_LENGTH;\n"
            f"        unpack(p, msg_.{m});\n"
            f"        msg_.{m}.seq = seq;\n"
            f"        if (!valid(msg_.{m})) return R_BAD_VALUE;\n"
            f"        break;")


def render() -> str:
    specs = list(MESSAGES.values())
    type_enum = ",\n".join(f"  MSG_{member_name(s).upper()} = 0x{s.type_id:02X}" for s in specs)
    union = "\n".join(f"    {s.name} {member_name(s)};" for s in specs)
    stats = "\n".join(f"  uint32_t {name};" for name in STATS)
    max_payload = max(s.size for s in specs)
    parts = [
        HEAD.format(version=PROTOCOL_VERSION, duty_full=DUTY_FULL_SCALE, max_frame=MAX_FRAME_BYTES,
                    max_raw=MAX_RAW_BYTES,
                    header=HEADER_BYTES, trailer=TRAILER_BYTES, crc_init=CRC_INIT, crc_poly=CRC_POLY,
                    crc_check=CRC_CHECK, max_payload=max_payload, hello=specs[0].name,
                    crc_table=_crc_table(), constants=_constants()),
        "enum MsgType {\n" + type_enum + "\n};",
        "/** X-macro over the table: X(StructName, union_member) for every message. */\n"
        "#define CLMR_PROTOCOL_MESSAGES(X) \\\n"
        + " \\\n".join(f"  X({s.name}, {member_name(s)})" for s in specs),
        *(_enum(cls, WIRE_TYPES[kind][2]) for cls, kind in enums().items()),
        *(_struct(s) for s in specs),
        MESSAGE.format(union=union),
        ENCODE,
        DECODER.format(stats=stats, cases="\n".join(_decode_case(s) for s in specs),
                       hello_type=f"{specs[0].name}::TYPE", n_types=len(specs),
                       candidates=", ".join(f"{{{n}, {t}}}" for n, t in CANDIDATES),
                       guard_flips=GUARD_FLIPS, history=HISTORY_BYTES),
        TAIL,
    ]
    return "\n\n".join(parts) + "\n"


def _constants() -> str:
    """The shared constants of the table (protocol.messages.CONSTANTS), one line each."""
    out = []
    for name, (value, ctype, doc) in CONSTANTS.items():
        literal = f"{value!r}f" if ctype == "float" else str(int(value))
        out.append(f"static const {ctype} {name} = {literal};  // {doc}")
    return "\n".join(out)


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
static const int16_t DUTY_FULL_SCALE = {duty_full};  // Command duties: +-DUTY_FULL_SCALE = +-100 % PWM
static const uint8_t MAX_FRAME_BYTES = {max_frame};    // whole frame on the wire, delimiter included
static const uint8_t MAX_PART_BYTES = {max_frame} - 1;  // COBS bytes + trailer, before the delimiter
static const uint8_t MAX_RAW_BYTES = {max_raw};      // header + payload
static const uint8_t HEADER_BYTES = {header};
static const uint8_t TRAILER_BYTES = {trailer};
static const uint8_t MAX_PAYLOAD_BYTES = {max_payload};  // largest payload in the table
static const uint16_t CRC_INIT = 0x{crc_init:04X};
static const uint16_t CRC_POLY = 0x{crc_poly:04X};
static const uint16_t CRC_CHECK = 0x{crc_check:04X};  // crc16("123456789")
{constants}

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

/** CRC-16/CCITT-FALSE, one byte: crc' = (crc << 8) ^ table[(crc >> 8) ^ data]. Always inlined: it is
 *  the inner loop of every frame (a call would cost about a third more cycles per byte on the AVR). */
inline __attribute__((always_inline)) uint16_t crc16_update(uint16_t crc, uint8_t data) {{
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

namespace detail {{
/** (bytes before the 0x00, type id) of every message, shortest first: the frames that may end at a
 *  delimiter after a rejected frame (in flash on the AVR). */
inline const uint8_t* frame_kinds() {{
  static const uint8_t kinds[{n_types}][2] CLMR_PROTO_PROGMEM = {{{candidates}}};
  return &kinds[0][0];
}}
inline uint8_t rom_u8(const uint8_t* p) {{
#if defined(__AVR__)
  return pgm_read_byte(p);
#else
  return *p;
#endif
}}
inline uint8_t popcount8(uint8_t x) {{
  uint8_t c = 0;
  for (; x; x = (uint8_t)(x & (x - 1))) ++c;
  return c;
}}
/** Whether CRC mismatch syn is that of at most one flipped bit in a frame of body_bytes COBS bytes. */
inline bool one_flip_syndrome(uint16_t syn, uint8_t body_bytes) {{
  if ((syn & (syn - 1)) == 0) return true;  // none, or one trailer bit
  for (uint8_t bit = 0; bit < 8; ++bit) {{
    uint16_t v = crc16_update(0, (uint8_t)(1u << bit));
    for (uint8_t k = 0; k < body_bytes; ++k) {{
      if (v == syn) return true;
      v = crc16_update(v, 0);
    }}
  }}
  return false;
}}
}}  // namespace detail

/** Streaming decoder: feed() one byte at a time; true when that byte completed a valid message,
 *  which message() then holds (and frame() its encoded bytes, e.g. to relay it verbatim).
 *  A rejected frame may end with an intact one whose delimiter was lost: the shortest valid suffix
 *  of a type's length that the guard allows is recovered (PROTOCOL.md section 2), as in Python. */
class Decoder {{
 public:
  Decoder() {{ memset(&stats, 0, sizeof stats); memset(&msg_, 0, sizeof msg_); reset(); }}

  /** Forget buffered bytes and sequence state (keeps the counters). */
  void reset() {{
    len_ = 0; start_ = 0; frame_at_ = 0; frame_len_ = 0; long_ = false; have_seq_ = false; last_seq_ = 0;
  }}

  bool feed(uint8_t b) {{
    if (len_ == BUFFER_BYTES) shift();
    buf_[len_++] = b;
    if (b != 0) {{
      if (!long_ && (uint8_t)(len_ - start_) > MAX_PART_BYTES) {{ ++stats.framing_errors; long_ = true; }}
      return false;
    }}
    const uint8_t end = (uint8_t)(len_ - 1), start = start_;
    const bool was_long = long_;
    start_ = len_;
    long_ = false;
    if (end == start) return false;  // empty frame
    return part(start, end, was_long);
  }}

  const Message& message() const {{ return msg_; }}
  const uint8_t* frame() const {{ return buf_ + frame_at_; }}  // valid until the next feed()
  uint8_t frameLength() const {{ return frame_len_; }}
  uint8_t peerVersion() const {{ return peer_version_; }}  // header version of the last mismatching frame

  Stats stats;

 private:
  enum Reason {{ R_OK, R_CRC, R_FRAMING, R_VERSION, R_UNKNOWN_TYPE, R_BAD_LENGTH, R_BAD_VALUE, R_NONE }};
  static const uint8_t BUFFER_BYTES = 2 * MAX_FRAME_BYTES;  // stream bytes, delimiters included
  static const uint8_t HISTORY_BYTES = {history};  // kept on a shift: what the guard and a frame need
  static const uint8_t GUARD_FLIPS = {guard_flips};

  /** Keep the last HISTORY_BYTES bytes (one move per BUFFER_BYTES - HISTORY_BYTES bytes received). */
  void shift() {{
    const uint8_t drop = (uint8_t)(BUFFER_BYTES - HISTORY_BYTES);
    memmove(buf_, buf_ + drop, HISTORY_BYTES);
    len_ = HISTORY_BYTES;
    start_ = start_ > drop ? (uint8_t)(start_ - drop) : 0;  // an over-long frame keeps its last bytes
  }}

  /** The frame buf_[start, end) ended by the 0x00 at end: accept it, or recover the one at its end. */
  bool part(uint8_t start, uint8_t end, bool was_long) {{
    const uint8_t n = (uint8_t)(end - start);
    Reason why = R_NONE;  // the over-long run was counted when it became one
    if (!was_long) {{
      why = process(start, n);
      if (why == R_OK) {{ frame_at_ = start; frame_len_ = n; return true; }}
    }}
    int16_t guard = -1;
    const uint8_t* kinds = detail::frame_kinds();
    for (uint8_t i = 0; i < {n_types}; ++i) {{
      const uint8_t len = detail::rom_u8(kinds + 2 * i), type = detail::rom_u8(kinds + 2 * i + 1);
      if (len >= n) break;
      const uint8_t k = (uint8_t)(end - len);
      if (buf_[k + 1] != PROTOCOL_VERSION || buf_[k + 2] != type) continue;
      if (guard < 0) guard = guard_length(end);
      if (len < guard) continue;
      if (process(k, len) == R_OK) {{
        if (why != R_NONE) ++stats.framing_errors;  // the rejected bytes before the recovered frame
        frame_at_ = k;
        frame_len_ = len;
        return true;
      }}
    }}
    count(why);
    return false;
  }}

  void count(Reason why) {{
    switch (why) {{
      case R_CRC: ++stats.crc_errors; break;
      case R_FRAMING: ++stats.framing_errors; break;
      case R_VERSION: ++stats.version_mismatch; peer_version_ = pending_peer_; break;
      case R_UNKNOWN_TYPE: ++stats.unknown_type; break;
      case R_BAD_LENGTH: ++stats.bad_length; break;
      case R_BAD_VALUE: ++stats.bad_value; break;
      default: break;
    }}
  }}

  /** Candidates shorter than this are not recovered at the delimiter at end: for each type T, could a
   *  T frame ending there (or one byte earlier, its 0x00 flipped into the last byte) have become
   *  these bytes by GUARD_FLIPS flips or fewer? (protocol.codec.guard_length, the same rule.) */
  uint8_t guard_length(uint8_t end) const {{
    const uint8_t avail = end < HISTORY_BYTES ? end : HISTORY_BYTES;  // bytes before end (since reset)
    const uint8_t last = detail::popcount8(buf_[end - 1]);
    const uint8_t* kinds = detail::frame_kinds();
    uint8_t g = 0;
    for (uint8_t i = 0; i < {n_types}; ++i) {{
      const uint8_t nt = detail::rom_u8(kinds + 2 * i), type = detail::rom_u8(kinds + 2 * i + 1);
      for (uint8_t h = 0; h < 2; ++h) {{  // h = 1: the frame's own 0x00 became the last byte
        const uint8_t blocks = (uint8_t)(nt + h);
        if (blocks <= g || nt + h > avail) continue;
        const uint8_t e = (uint8_t)(end - h), s = (uint8_t)(e - nt);
        const uint8_t a = buf_[s + 1], b = buf_[s + 2];
        const uint8_t cost = (uint8_t)((h ? last : 0) + detail::popcount8((uint8_t)(a ^ PROTOCOL_VERSION)) +
                                       detail::popcount8((uint8_t)(b ^ type)));
        if (cost > GUARD_FLIPS) continue;
        uint8_t zeros = 0;
        for (uint8_t j = s; j < e; ++j) zeros = (uint8_t)(zeros + (buf_[j] == 0));
        zeros = (uint8_t)(zeros - (a == 0) - (b == 0));
        if (cost + zeros > GUARD_FLIPS) continue;
        const uint8_t spare = (uint8_t)(GUARD_FLIPS - cost - zeros);
        if (zeros > 1 || spare > 2 || (zeros && spare) || could_be_corrupted(s, e, type, spare)) g = blocks;
      }}
    }}
    return g;
  }}

  /** Whether buf_[s, e) may have a valid CRC once its version and type bytes are those of type, its
   *  one 0x00 (if any; then spare is 0) one flipped bit, and at most spare (0 to 2) more bits flipped. */
  bool could_be_corrupted(uint8_t s, uint8_t e, uint8_t type, uint8_t spare) const {{
    int16_t zero_at = -1;
    for (uint8_t j = s; j < e; ++j) {{
      if (buf_[j] == 0 && j != s + 1 && j != s + 2) zero_at = j;
    }}
    if (zero_at < 0) return crc_within(s, e, type, 0, 0, spare);
    for (uint8_t bit = 0; bit < 8; ++bit) {{
      if (crc_within(s, e, type, (uint8_t)zero_at, (uint8_t)(1u << bit), 0)) return true;
    }}
    return false;
  }}

  /** crc_within for buf_[s, e) with bytes s+1, s+2 replaced by the header of type and, if fill is
   *  non-zero, the byte at fill_at by fill. */
  bool crc_within(uint8_t s, uint8_t e, uint8_t type, uint8_t fill_at, uint8_t fill, uint8_t spare) const {{
    const uint8_t t = (uint8_t)(e - TRAILER_BYTES);
    uint8_t tr[TRAILER_BYTES];
    for (uint8_t j = 0; j < TRAILER_BYTES; ++j) {{
      tr[j] = (fill && (uint8_t)(t + j) == fill_at) ? fill : buf_[t + j];
    }}
    const int32_t want = get_trailer(tr);
    if (want < 0) return spare > 0;  // one more flip might mend the trailer: assume it does
    uint16_t crc = CRC_INIT;
    for (uint8_t j = s; j < t; ++j) {{
      uint8_t v = buf_[j];
      if (j == s + 1) v = PROTOCOL_VERSION;
      else if (j == s + 2) v = type;
      else if (fill && j == fill_at) v = fill;
      crc = crc16_update(crc, v);
    }}
    const uint16_t syn = (uint16_t)(crc ^ (uint16_t)want);
    if (syn == 0 || spare == 0) return syn == 0;
    // the polynomial has the factor x + 1: the mismatch has the parity of the number of flips
    if ((detail::popcount8((uint8_t)(syn >> 8)) ^ detail::popcount8((uint8_t)syn)) & 1)
      return detail::one_flip_syndrome(syn, (uint8_t)(t - s));
    return spare > 1;  // even: none or two flips; two might do, assume they do
  }}

  /** Checks of one frame buf_[at, at + n): R_OK (accepted: message, sequence counters, frames) or the
   *  reason it is rejected (counted by the caller, unless a frame at its end is recovered). */
  Reason process(uint8_t at, uint8_t n) {{
    if (n < 1 + HEADER_BYTES + TRAILER_BYTES || n > MAX_PART_BYTES) return R_FRAMING;
    const uint8_t* f = buf_ + at;
    const uint8_t e = (uint8_t)(n - TRAILER_BYTES);
    const int32_t crc = get_trailer(f + e);
    if (crc < 0 || (uint16_t)crc != crc16(f, e)) return R_CRC;
    uint8_t raw[MAX_RAW_BYTES];
    const int r = cobs_decode(f, e, raw, sizeof raw);
    if (r < (int)HEADER_BYTES) return R_FRAMING;
    const uint8_t body = (uint8_t)r;
    const uint8_t type = raw[1];
    const uint16_t seq = detail::get_u16(raw + 2);
    if (raw[0] != PROTOCOL_VERSION) {{
      if (type != {hello_type}) {{ pending_peer_ = raw[0]; return R_VERSION; }}
      ++stats.version_mismatch;  // a Hello of another version is still delivered
      peer_version_ = raw[0];
    }}
    const uint8_t plen = (uint8_t)(body - HEADER_BYTES);
    const uint8_t* p = raw + HEADER_BYTES;
    switch (type) {{
{cases}
      default:
        return R_UNKNOWN_TYPE;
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
    return R_OK;
  }}

  uint8_t buf_[BUFFER_BYTES];
  uint8_t len_;
  uint8_t start_;  // where the frame being received starts in buf_
  uint8_t frame_at_;
  uint8_t frame_len_;
  uint8_t peer_version_ = 0;
  uint8_t pending_peer_ = 0;
  bool long_;  // the frame being received is over-long (counted)
  bool have_seq_;
  uint16_t last_seq_;
  Message msg_;
}};"""

TAIL = """\
}  // namespace proto
}  // namespace clmr

#endif  // CLMR_PROTOCOL_H"""
