#include "duty.h"

uint16_t duty_to_ticks(int16_t duty, uint16_t period_ticks) {
  uint32_t mag = (uint32_t)(duty < 0 ? -(int32_t)duty : duty);
  if (mag > (uint32_t)kDutyFull) mag = kDutyFull;
  return (uint16_t)((mag * period_ticks + kDutyFull / 2) / kDutyFull);
}

uint16_t pwm_period_ticks(uint32_t f_cpu, uint32_t pwm_hz) {
  return (uint16_t)((f_cpu + pwm_hz / 2) / pwm_hz);
}

BridgeOutput bridge_output(int16_t duty, uint16_t period_ticks, bool armed, bool brake) {
  BridgeOutput out = {0, false, false};
  if (!armed) return out;  // coast: EN low, PWM low
  out.enable = true;       // brake: EN high, PWM low (low-side short on PWM+DIR+EN drivers)
  if (brake) return out;
  out.high_ticks = duty_to_ticks(duty, period_ticks);
  out.reverse = duty < 0;
  return out;
}
