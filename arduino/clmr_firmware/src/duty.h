// Duty mapping: the wire's signed duty (units of 1e-4, +-10000 = +-100 %) to the timer's
// compare value and a direction pin, and the PWM frequency to the timer's TOP.
#pragma once

#include <stdint.h>

constexpr int16_t kDutyFull = 10000;  // 100 %

struct BridgeOutput {
  uint16_t high_ticks;  // timer ticks high per period, 0 .. period (period = TOP + 1)
  bool reverse;         // DIR pin low
  bool enable;          // EN pin high
};

inline bool duty_valid(int16_t duty) { return duty >= -kDutyFull && duty <= kDutyFull; }

// |duty| of the period in ticks, rounded to nearest; duty must be valid.
uint16_t duty_to_ticks(int16_t duty, uint16_t period_ticks);

// Fast PWM with TOP in ICR, prescaler 1: f = f_cpu / (TOP + 1). Returns the period TOP + 1.
uint16_t pwm_period_ticks(uint32_t f_cpu, uint32_t pwm_hz);

// What one bridge's pins do for a duty, given whether the MCU is armed and whether to brake.
BridgeOutput bridge_output(int16_t duty, uint16_t period_ticks, bool armed, bool brake);
