// Duty mapping: the wire's signed duty (units of 1e-4, +-10000 = +-100 %) to the timer's
// compare value and a direction pin, and the PWM frequency to the timer's TOP.
#pragma once

#include <stdint.h>

#include "protocol/clmr_protocol.h"

constexpr int16_t kDutyFull = clmr::proto::DUTY_FULL_SCALE;  // 100 % (protocol.messages)

struct BridgeOutput {
  uint16_t high_ticks;  // timer ticks high per period, 0 .. period (period = TOP + 1)
  bool reverse;         // DIR pin low
  bool enable;          // EN pin high
};

inline bool duty_valid(int16_t duty) { return duty >= -kDutyFull && duty <= kDutyFull; }

// Fast PWM with TOP in ICR, prescaler 1: f = f_cpu / (TOP + 1), and the duty scale of that period.
struct PwmTiming {
  uint16_t period_ticks;  // TOP + 1
  uint32_t scale;         // period_ticks * 2^20 / 10000, rounded: no division per command
};

PwmTiming pwm_timing(uint32_t f_cpu, uint32_t pwm_hz);

// |duty| of the period in ticks: (|duty| scale + 2^19) >> 20, within 0.505 tick of the exact
// |duty| period / 10000 (the scale's rounding adds at most 10000 / 2^21 tick), clamped to the period.
uint16_t duty_to_ticks(int16_t duty, const PwmTiming& t);

// What one bridge's pins do: brake (EN high, PWM low; duty ignored) when brake is set, else the
// duty when drive is set (armed), else coast (EN low). Braking is passive: it needs no arming.
BridgeOutput bridge_output(int16_t duty, const PwmTiming& t, bool drive, bool brake);
