// Host test runner. `firmware_tests` runs every TEST; `firmware_tests --boot-config` prints the
// firmware's boot Config (tests/firmware/test_firmware_host.py compares it with the message table);
// `firmware_tests --duty HZ...` prints, per PWM frequency, the period and the high ticks of every
// wire duty 0..10000 (the SIL device's sim/device/firmware_model.py must give the same);
// `firmware_tests --script [estop-open]` runs the state machine on the shim (booted with the
// e-stop loop open if asked) from stdin lines `b T_US HEX` (bytes received at T), `p T_US` (a
// loop poll at T), `e 0|1` (the e-stop loop closed/open), `v MV` (the battery sense reads MV),
// `r N` (Serial1's ring has room for N more bytes), `q D S` (the encoders have counted D and S
// invalid transitions since reset), `k 0|1` (the reset button released/pressed), `x T_US` (the MCU
// restarts at T: a new Firmware begun on the board, the EEPROM and the inputs kept), `s` (print the
// state: armed status faults last_cmd_seq, then enable high_ticks reverse of both bridges, then the
// Fault messages sent since the last state line as code:detail, then the reset Logs (RESET,
// RESET_REFUSED) as Lcode:arg).
#include <stdlib.h>
#include <string.h>

#include <vector>

#include "app.h"
#include "check.h"
#include "duty.h"
#include "hal.h"
#include "hal_shim.h"
#include "settings.h"

namespace check {
Test* registry = nullptr;
int failures = 0;
static const char* current = "";
void fail(const char* file, int line, const char* expr, long long a, long long b, bool show) {
  ++failures;
  if (show) printf("FAIL %s (%s:%d): %s  [%lld vs %lld]\n", current, file, line, expr, a, b);
  else printf("FAIL %s (%s:%d): %s\n", current, file, line, expr);
}
}  // namespace check

static int run_script(bool estop_open) {
  shim::reset();
  shim::board.estop_open = estop_open;
  Firmware fw;
  fw.begin(shim::board.now_us);
  char line[512];
  while (fgets(line, sizeof line, stdin)) {
    shim::board.tx_room = 1u << 20;
    unsigned long t = 0;
    if (line[0] == 'b') {
      char hex[400];
      if (sscanf(line + 1, "%lu %399s", &t, hex) != 2) return 3;
      shim::board.now_us = (uint32_t)t;
      for (const char* h = hex; h[0] && h[1]; h += 2) {
        unsigned v = 0;
        if (sscanf(h, "%2x", &v) != 1) return 3;
        fw.on_byte((uint8_t)v, shim::board.now_us);
      }
    } else if (line[0] == 'p') {
      if (sscanf(line + 1, "%lu", &t) != 1) return 3;
      shim::board.now_us = (uint32_t)t;
      fw.poll(shim::board.now_us);
    } else if (line[0] == 'e' || line[0] == 'v' || line[0] == 'k') {
      if (sscanf(line + 1, "%lu", &t) != 1) return 3;
      if (line[0] == 'e') shim::board.estop_open = t != 0;
      else if (line[0] == 'k') shim::board.reset_button = t != 0;
      else shim::board.battery_mv = (uint16_t)t;
    } else if (line[0] == 'x') {
      if (sscanf(line + 1, "%lu", &t) != 1) return 3;
      const std::vector<uint8_t> sent = shim::board.tx;  // the state line reports what went out
      shim::power_cycle();
      shim::board.now_us = (uint32_t)t;
      shim::board.tx = sent;
      fw = Firmware();
      fw.begin(shim::board.now_us);
    } else if (line[0] == 'r') {
      if (sscanf(line + 1, "%lu", &t) != 1) return 3;
      shim::board.relay_room = t;
    } else if (line[0] == 'q') {
      unsigned d = 0, st = 0;
      if (sscanf(line + 1, "%u %u", &d, &st) != 2) return 3;
      shim::board.enc_errors[0] = (uint16_t)d;
      shim::board.enc_errors[1] = (uint16_t)st;
    } else if (line[0] == 's') {
      const BridgeOutput* b = shim::board.bridge;
      printf("%d %u %u %u %d %u %d %d %u %d", fw.armed(), fw.status(), fw.faults(), fw.last_cmd_seq(),
             b[0].enable, b[0].high_ticks, b[0].reverse, b[1].enable, b[1].high_ticks, b[1].reverse);
      proto::Decoder sent;  // then the Fault messages sent since the last state line, as code:detail
      std::vector<proto::Log> resets;
      for (uint8_t x : shim::board.tx) {
        if (!sent.feed(x)) continue;
        const proto::Message& m = sent.message();
        if (m.type == proto::MSG_FAULT) printf(" %u:%lu", m.fault.code, (unsigned long)m.fault.detail);
        if (m.type == proto::MSG_LOG && (m.log.code == proto::LogCode::RESET || m.log.code == proto::LogCode::RESET_REFUSED))
          resets.push_back(m.log);
      }
      for (const proto::Log& l : resets) printf(" L%u:%ld", l.code, (long)l.arg);
      printf("\n");
      shim::board.tx.clear();
    } else {
      return 3;
    }
  }
  return 0;
}

int main(int argc, char** argv) {
  if (argc > 1 && !strcmp(argv[1], "--boot-config")) {
    proto::Config c = boot_config();
    printf("watchdog_ms=%u\nfeedback_period_us=%lu\npwm_hz=%lu\ndrive_cpr=%u\nsteer_cpr=%u\ntelemetry_relay=%u\n",
           c.watchdog_ms, (unsigned long)c.feedback_period_us, (unsigned long)c.pwm_hz, c.drive_cpr, c.steer_cpr,
           c.telemetry_relay);
    return 0;
  }
  if (argc > 1 && !strcmp(argv[1], "--duty")) {
    for (int i = 2; i < argc; ++i) {
      const PwmTiming t = pwm_timing(hal::kCpuHz, strtoul(argv[i], nullptr, 10));
      printf("%s %u", argv[i], t.period_ticks);
      for (int16_t d = 0; d <= kDutyFull; ++d) printf(" %u", duty_to_ticks(d, t));
      printf("\n");
    }
    return 0;
  }
  if (argc > 1 && !strcmp(argv[1], "--script")) return run_script(argc > 2 && !strcmp(argv[2], "estop-open"));
  int n = 0;
  for (check::Test* t = check::registry; t; t = t->next) {
    if (argc > 1 && !strstr(t->name, argv[1])) continue;
    check::current = t->name;
    const int before = check::failures;
    t->fn();
    printf("%s %s\n", check::failures == before ? "ok  " : "FAIL", t->name);
    ++n;
  }
  printf("%d tests, %d failed checks\n", n, check::failures);
  return check::failures ? 1 : (n ? 0 : 2);
}
