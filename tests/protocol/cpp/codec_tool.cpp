// Host test driver of the generated C++ codec (arduino/clmr_firmware/src/protocol/clmr_protocol.h).
//   codec_tool selftest        unit checks; exit 1 on the first failure
//   codec_tool decode          stdin: records [u32 LE length][stream bytes]; for each stream a fresh
//                              Decoder; prints "msg <type> <seq> <payload hex>" per message, then
//                              "stats <counters...>" and "end"
//   codec_tool encode          stdin lines "<type> <seq> <payload hex>": unpack, encode, print frame hex
//   codec_tool flips K         stdin lines "<frame hex>": feeds every corruption of exactly K bits (K <= 3)
//                              of each frame, followed by a 0x00, to a fresh Decoder; prints
//                              "flips <frames> <corruptions> <accepted>"
//   codec_tool flips K ctx     the same between two intact frames (a Ping before, a Command after, no
//                              extra 0x00); accepted counts the messages other than those two
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "protocol/clmr_protocol.h"

using namespace clmr::proto;

static int failures = 0;
static int checks = 0;
#define CHECK(cond)                                                   \
  do {                                                                \
    ++checks;                                                         \
    if (!(cond)) {                                                    \
      fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
      ++failures;                                                     \
    }                                                                 \
  } while (0)

static void print_hex(const uint8_t* p, size_t n) {
  for (size_t i = 0; i < n; ++i) printf("%02x", p[i]);
}

static void print_message(const Message& m) {
  uint8_t payload[MAX_PAYLOAD_BYTES];
  size_t n = 0;
  switch (m.type) {
#define CASE(T, member) \
  case T::TYPE: pack(m.member, payload); n = T::PAYLOAD_BYTES; break;
    CLMR_PROTOCOL_MESSAGES(CASE)
#undef CASE
    default: break;
  }
  printf("msg %u %u ", (unsigned)m.type, (unsigned)m.seq);
  print_hex(payload, n);
  printf("\n");
}

static void print_stats(const Stats& s) {
  printf("stats %lu %lu %lu %lu %lu %lu %lu %lu %lu\n", (unsigned long)s.frames, (unsigned long)s.crc_errors,
         (unsigned long)s.framing_errors, (unsigned long)s.unknown_type, (unsigned long)s.bad_length,
         (unsigned long)s.version_mismatch, (unsigned long)s.bad_value, (unsigned long)s.seq_gaps,
         (unsigned long)s.seq_lost);
}

static int run_decode() {
  static uint8_t stream[1 << 20];
  uint8_t len_bytes[4];
  while (fread(len_bytes, 1, 4, stdin) == 4) {
    const uint32_t n = detail::get_u32(len_bytes);
    if (n > sizeof stream || fread(stream, 1, n, stdin) != n) return 2;
    Decoder dec;
    for (uint32_t i = 0; i < n; ++i) {
      if (dec.feed(stream[i])) print_message(dec.message());
    }
    print_stats(dec.stats);
    printf("end\n");
  }
  return 0;
}

static int hex_value(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  return -1;
}

static int run_encode() {
  char line[512];
  while (fgets(line, sizeof line, stdin)) {
    unsigned type = 0, seq = 0;
    char hex[300] = {0};
    if (sscanf(line, "%u %u %299s", &type, &seq, hex) < 2) return 2;
    uint8_t payload[MAX_PAYLOAD_BYTES] = {0};
    const size_t hn = strlen(hex) / 2;
    for (size_t i = 0; i < hn && i < sizeof payload; ++i)
      payload[i] = (uint8_t)(hex_value(hex[2 * i]) << 4 | hex_value(hex[2 * i + 1]));
    uint8_t out[MAX_FRAME_BYTES];
    size_t n = 0;
    switch (type) {
#define CASE(T, member)                 \
  case T::TYPE: {                       \
    T m;                                \
    memset(&m, 0, sizeof m);            \
    unpack(payload, m);                 \
    m.seq = (uint16_t)seq;              \
    n = encode(m, out, sizeof out);     \
    break;                              \
  }
      CLMR_PROTOCOL_MESSAGES(CASE)
#undef CASE
      default: break;
    }
    if (n == 0) {
      printf("ERR\n");
    } else {
      print_hex(out, n);
      printf("\n");
    }
  }
  return 0;
}

template <typename T>
static void round_trip(T m) {
  uint8_t out[MAX_FRAME_BYTES];
  const size_t n = encode(m, out, sizeof out);
  CHECK(n > 0 && n <= MAX_FRAME_BYTES);
  CHECK(out[n - 1] == 0);
  for (size_t i = 0; i + 1 < n; ++i) CHECK(out[i] != 0);
  CHECK(encode(m, out, n - 1) == 0);  // one byte short: refused, not overrun
  Decoder dec;
  bool got = false;
  for (size_t i = 0; i < n; ++i) got = dec.feed(out[i]);
  CHECK(got);
  CHECK(dec.message().type == T::TYPE);
  CHECK(dec.message().seq == m.seq);
  CHECK(dec.frameLength() == n - 1 && memcmp(dec.frame(), out, n - 1) == 0);  // verbatim relay
  uint8_t a[T::PAYLOAD_BYTES], b[T::PAYLOAD_BYTES];
  pack(m, a);
  switch (T::TYPE) {
#define CASE(U, member) \
  case U::TYPE: pack(dec.message().member, b); break;
    CLMR_PROTOCOL_MESSAGES(CASE)
#undef CASE
    default: break;
  }
  CHECK(memcmp(a, b, sizeof a) == 0);
}

static int run_selftest() {
  const uint8_t check[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
  CHECK(crc16(check, 9) == CRC_CHECK);
  CHECK(CRC_CHECK == 0x29B1);
  // the table-driven update equals the bitwise definition for every register value and byte
  bool crc_ok = true;
  for (uint32_t reg = 0; reg <= 0xFFFF; ++reg) {
    for (uint32_t byte = 0; byte <= 0xFF; ++byte) {
      uint16_t bitwise = (uint16_t)(reg ^ (byte << 8));
      for (int k = 0; k < 8; ++k) bitwise = (uint16_t)((bitwise & 0x8000) ? (bitwise << 1) ^ CRC_POLY : bitwise << 1);
      if (crc16_update((uint16_t)reg, (uint8_t)byte) != bitwise) crc_ok = false;
    }
  }
  CHECK(crc_ok);

  // COBS: zero-only, zero-free and mixed blocks
  const uint8_t z[3] = {0, 0, 0};
  uint8_t enc[300], dec[300];
  size_t n = cobs_encode(z, 3, enc, sizeof enc);
  CHECK(n == 4 && enc[0] == 1 && enc[1] == 1 && enc[2] == 1 && enc[3] == 1);
  CHECK(cobs_decode(enc, n, dec, sizeof dec) == 3 && memcmp(dec, z, 3) == 0);
  CHECK(cobs_encode(z, 3, enc, 3) == 0);
  uint8_t ones[254];
  memset(ones, 0x11, sizeof ones);
  n = cobs_encode(ones, sizeof ones, enc, sizeof enc);
  CHECK(n == 255 && enc[0] == 0xFF);  // a final full block takes no trailing code byte
  CHECK(cobs_decode(enc, n, dec, sizeof dec) == 254 && memcmp(dec, ones, 254) == 0);
  const uint8_t past_end[2] = {5, 1};
  CHECK(cobs_decode(past_end, 2, dec, sizeof dec) == -1);
  CHECK(cobs_decode(enc, n, dec, 10) == -1);  // output capacity is respected

  // trailer: every CRC value round-trips through 3 bytes of the form 0b11xxxxxx, never 0x00
  bool trailer_ok = true;
  for (uint32_t v = 0; v <= 0xFFFF; ++v) {
    uint8_t t[3];
    put_trailer(t, (uint16_t)v);
    trailer_ok = trailer_ok && t[0] >= 0xC0 && t[1] >= 0xC0 && t[2] >= 0xC0 && get_trailer(t) == (int32_t)v;
  }
  CHECK(trailer_ok);
  const uint8_t bad_trailer[3] = {0xC0, 0x7F, 0xC0};
  const uint8_t low_bits[3] = {0xC0, 0xC0, 0xC1};
  CHECK(get_trailer(bad_trailer) == -1 && get_trailer(low_bits) == -1);

  // every message type round-trips, the relay copy equals the wire bytes
  Hello h; memset(&h, 0, sizeof h); h.protocol_version = PROTOCOL_VERSION; h.build_id = 0xDEADBEEF; round_trip(h);
  Command c; memset(&c, 0, sizeof c); c.seq = 65535; c.drive_duty = -10000; c.steer_duty = 10000;
  c.flags = CommandFlags::ENABLE | CommandFlags::BRAKE; round_trip(c);
  Feedback f; memset(&f, 0, sizeof f); f.drive_count = -5; f.steer_sensor = 0xFFFF; f.status = Status::ARMED; round_trip(f);
  Config cf; memset(&cf, 0, sizeof cf); cf.pwm_hz = 20000; round_trip(cf);
  ConfigAck ca; memset(&ca, 0, sizeof ca); ca.result = ConfigResult::CLAMPED; round_trip(ca);
  TelemetryState ts; memset(&ts, 0, sizeof ts); ts.x = 1.5f; ts.theta = -3.25f; round_trip(ts);
  TelemetryControl tc; memset(&tc, 0, sizeof tc); tc.eps_hat = 0.125f; tc.period_error_us = -7; round_trip(tc);
  Ping p; memset(&p, 0, sizeof p); p.host_time_us = 123; round_trip(p);
  Pong po; memset(&po, 0, sizeof po); round_trip(po);
  Fault fa; memset(&fa, 0, sizeof fa); fa.code = FaultCode::WATCHDOG; round_trip(fa);
  Log lg; memset(&lg, 0, sizeof lg); lg.arg = -1; round_trip(lg);

  // out-of-range commands are neither encoded nor accepted
  uint8_t out[MAX_FRAME_BYTES];
  Command bad = c;
  bad.drive_duty = 10001;
  CHECK(encode(bad, out, sizeof out) == 0);
  bad = c;
  bad.flags = 0x10;  // first undefined CommandFlags bit
  CHECK(encode(bad, out, sizeof out) == 0);

  // an over-long run is one framing error; the next frame after a delimiter is recovered
  Decoder d;
  for (int i = 0; i < 200; ++i) CHECK(!d.feed(0x42));
  CHECK(!d.feed(0));
  CHECK(d.stats.framing_errors == 1);
  n = encode(p, out, sizeof out);
  bool got = false;
  for (size_t i = 0; i < n; ++i) got = d.feed(out[i]);
  CHECK(got && d.message().type == Ping::TYPE && d.message().ping.host_time_us == 123);
  CHECK(d.stats.frames == 1);

  // a frame after garbage or a truncated frame without a delimiter is recovered, frame() is its bytes;
  // the rejected bytes before it are one framing error; after over-long garbage too
  {
    const uint8_t garbage[] = {0x13, 0x37, 0xFE, 0x55, 0x01};
    uint8_t cmd[MAX_FRAME_BYTES];
    const size_t cn = encode(c, cmd, sizeof cmd);
    for (int variant = 0; variant < 3; ++variant) {
      Decoder r;
      if (variant == 0) for (size_t i = 0; i < sizeof garbage; ++i) r.feed(garbage[i]);
      if (variant == 1) for (size_t i = 0; i < cn / 2; ++i) r.feed(cmd[i]);
      if (variant == 2) for (int i = 0; i < 300; ++i) r.feed((uint8_t)(0x41 + i % 7));
      Ping q;
      q.seq = 0x1234;
      q.host_time_us = 0x89ABCDEFu;  // zero-free: a zero-heavy short frame may alias a longer type
      n = encode(q, out, sizeof out);
      bool ok = false;
      for (size_t i = 0; i < n; ++i) ok = r.feed(out[i]);
      CHECK(ok && r.message().type == Ping::TYPE && r.message().ping.host_time_us == 0x89ABCDEFu);
      CHECK(r.frameLength() == n - 1 && memcmp(r.frame(), out, n - 1) == 0);
      CHECK(r.stats.frames == 1 && r.stats.framing_errors == 1 && r.stats.crc_errors == 0);
    }
  }

  // sequence gaps: 65535 -> 0 is no gap, 0 -> 3 loses two, a Hello restarts tracking
  Decoder g;
  const uint16_t seqs[] = {65534, 65535, 0, 3};
  for (unsigned k = 0; k < 4; ++k) {
    p.seq = seqs[k];
    n = encode(p, out, sizeof out);
    for (size_t i = 0; i < n; ++i) g.feed(out[i]);
  }
  CHECK(g.stats.frames == 4 && g.stats.seq_gaps == 1 && g.stats.seq_lost == 2);
  h.seq = 9;
  n = encode(h, out, sizeof out);
  for (size_t i = 0; i < n; ++i) g.feed(out[i]);
  CHECK(g.stats.seq_gaps == 1);

  printf("selftest: %d checks, %d failures\n", checks, failures);
  return failures == 0 ? 0 : 1;
}

static bool accepts(const uint8_t* f, size_t n) {
  Decoder d;
  bool got = false;
  for (size_t i = 0; i < n; ++i) got |= d.feed(f[i]);
  got |= d.feed(0);
  return got;
}

static uint8_t ctx_before[MAX_FRAME_BYTES], ctx_after[MAX_FRAME_BYTES];
static size_t ctx_before_n = 0, ctx_after_n = 0;

static bool is_frame(const Decoder& d, const uint8_t* f, size_t n) {
  return d.frameLength() == n - 1 && memcmp(d.frame(), f, n - 1) == 0;
}

/** Messages other than the two intact neighbours, for corruption f[0..n) between them. */
static unsigned long accepts_in_context(const uint8_t* f, size_t n) {
  Decoder d;
  unsigned long other = 0;
  for (size_t i = 0; i < ctx_before_n; ++i) d.feed(ctx_before[i]);
  for (size_t i = 0; i < n; ++i) other += d.feed(f[i]) && !is_frame(d, ctx_before, ctx_before_n);
  for (size_t i = 0; i < ctx_after_n; ++i) other += d.feed(ctx_after[i]) && !is_frame(d, ctx_after, ctx_after_n);
  return other;
}

static int run_flips(int k, bool context) {
  if (context) {
    Ping before;
    before.seq = 0x2222;
    before.host_time_us = 0x13579BDFu;
    ctx_before_n = encode(before, ctx_before, sizeof ctx_before);
    Command after;
    after.seq = 0x2224;
    after.drive_duty = 1234;
    after.steer_duty = -4321;
    after.flags = CommandFlags::ENABLE;
    ctx_after_n = encode(after, ctx_after, sizeof ctx_after);
  }
  char line[512];
  unsigned long frames = 0, tried = 0, accepted = 0;
  while (fgets(line, sizeof line, stdin)) {
    uint8_t f[MAX_FRAME_BYTES];
    const size_t n = strlen(line) / 2;
    if (n == 0 || n > sizeof f) return 2;
    for (size_t i = 0; i < n; ++i) f[i] = (uint8_t)(hex_value(line[2 * i]) << 4 | hex_value(line[2 * i + 1]));
    const size_t bits = n * 8;
    ++frames;
    for (size_t a = 0; a < bits; ++a) {
      f[a >> 3] ^= (uint8_t)(1u << (a & 7));
      if (k == 1) { ++tried; accepted += context ? accepts_in_context(f, n) : accepts(f, n); }
      for (size_t b = a + 1; k >= 2 && b < bits; ++b) {
        f[b >> 3] ^= (uint8_t)(1u << (b & 7));
        if (k == 2) { ++tried; accepted += context ? accepts_in_context(f, n) : accepts(f, n); }
        for (size_t c = b + 1; k == 3 && c < bits; ++c) {
          f[c >> 3] ^= (uint8_t)(1u << (c & 7));
          ++tried;
          accepted += context ? accepts_in_context(f, n) : accepts(f, n);
          f[c >> 3] ^= (uint8_t)(1u << (c & 7));
        }
        f[b >> 3] ^= (uint8_t)(1u << (b & 7));
      }
      f[a >> 3] ^= (uint8_t)(1u << (a & 7));
    }
  }
  printf("flips %lu %lu %lu\n", frames, tried, accepted);
  return 0;
}

int main(int argc, char** argv) {
  if (argc < 2) return 2;
  if (strcmp(argv[1], "selftest") == 0) return run_selftest();
  if (strcmp(argv[1], "decode") == 0) return run_decode();
  if (strcmp(argv[1], "encode") == 0) return run_encode();
  if (strcmp(argv[1], "flips") == 0 && argc > 2) return run_flips(atoi(argv[2]), argc > 3 && strcmp(argv[3], "ctx") == 0);
  return 2;
}
