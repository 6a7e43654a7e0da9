#include "duty.h"

PwmTiming pwm_timing(uint32_t f_cpu, uint32_t pwm_hz) {
  PwmTiming t;
  t.period_ticks = (uint16_t)((f_cpu + pwm_hz / 2) / pwm_hz);
  t.scale = (((uint32_t)t.period_ticks << 20) + kDutyFull / 2) / kDutyFull;
  return t;
}

uint16_t duty_to_ticks(int16_t duty, const PwmTiming& t) {
  uint32_t mag = (uint32_t)(duty < 0 ? -(int32_t)duty : duty);
  if (mag > (uint32_t)kDutyFull) mag = kDutyFull;
  const uint16_t ticks = (uint16_t)((mag * t.scale + (1UL << 19)) >> 20);
  return ticks > t.period_ticks ? t.period_ticks : ticks;
}

BridgeOutput bridge_output(int16_t duty, const PwmTiming& t, bool drive, bool brake) {
  BridgeOutput out = {0, false, false};
  if (brake) {             // brake: EN high, PWM low (low-side short on PWM+DIR+EN drivers)
    out.enable = true;
    return out;
  }
  if (!drive) return out;  // coast: EN low, PWM low
  out.enable = true;
  out.high_ticks = duty_to_ticks(duty, t);
  out.reverse = duty < 0;
  return out;
}
