#include "settings.h"

#include "fw_config.h"

proto::Config boot_config() {
  proto::Config c;
  memset(&c, 0, sizeof c);
  c.watchdog_ms = 100;  // protocol.messages.Config defaults
  c.feedback_period_us = 10000;
  c.pwm_hz = 20000;
  c.drive_cpr = 2048;
  c.steer_cpr = 2048;
  c.telemetry_relay = 1;
  return c;
}

namespace {
template <typename T>
T clip(T v, T lo, T hi) { return v < lo ? lo : (v > hi ? hi : v); }
}  // namespace

uint8_t clamp_config(const proto::Config& in, proto::Config& applied) {
  if (in.drive_cpr == 0 || in.steer_cpr == 0) return proto::ConfigResult::REJECTED;
  proto::Config c = in;
  c.watchdog_ms = clip<uint16_t>(in.watchdog_ms, fw::kWatchdogMsMin, fw::kWatchdogMsMax);
  c.feedback_period_us = clip<uint32_t>(in.feedback_period_us, fw::kFeedbackUsMin, fw::kFeedbackUsMax);
  c.pwm_hz = clip<uint32_t>(in.pwm_hz, fw::kPwmHzMin, fw::kPwmHzMax);
  c.telemetry_relay = in.telemetry_relay ? 1 : 0;
  const bool same = c.watchdog_ms == in.watchdog_ms && c.feedback_period_us == in.feedback_period_us &&
                    c.pwm_hz == in.pwm_hz && c.telemetry_relay == in.telemetry_relay;
  applied = c;
  return same ? proto::ConfigResult::OK : proto::ConfigResult::CLAMPED;
}
