// Host test runner. `firmware_tests` runs every TEST; `firmware_tests --boot-config` prints the
// firmware's boot Config (tests/firmware/test_firmware_host.py compares it with the message table);
// `firmware_tests --duty HZ...` prints, per PWM frequency, the period and the high ticks of every
// wire duty 0..10000 (the SIL device's sim/device/firmware.py must give the same).
#include <stdlib.h>
#include <string.h>

#include "check.h"
#include "duty.h"
#include "hal.h"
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
