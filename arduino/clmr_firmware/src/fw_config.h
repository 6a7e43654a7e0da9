// Firmware identity and limits: version reported in Hello, the ranges a Config is clamped to,
// battery thresholds. The boot configuration is the message table's defaults (protocol.messages).
#pragma once

#include <stdint.h>

#ifndef CLMR_BUILD_ID
#define CLMR_BUILD_ID 0UL  // the Makefile passes the first 8 hex digits of the git commit
#endif

namespace fw {

constexpr uint8_t kVersionMajor = 0;
constexpr uint8_t kVersionMinor = 1;
constexpr uint8_t kVersionPatch = 0;
constexpr uint32_t kBuildId = CLMR_BUILD_ID;

// Config limits (outside: clamped, ConfigAck.result = CLAMPED)
constexpr uint16_t kWatchdogMsMin = 5, kWatchdogMsMax = 5000;
constexpr uint32_t kFeedbackUsMin = 500, kFeedbackUsMax = 1000000;
constexpr uint32_t kPwmHzMin = 16000, kPwmHzMax = 40000;  // >= 16 kHz: inaudible, H-bridge friendly

// Battery (mV): below kBatteryAbsentMv the sense is taken as not wired (reported 0)
constexpr uint16_t kBatteryAbsentMv = 1000;
constexpr uint16_t kLowBatteryMv = 10800;     // Status.LOW_BATTERY
constexpr uint16_t kUndervoltageMv = 9900;    // Faults.UNDERVOLTAGE, outputs off
constexpr uint8_t kBatteryFilterShift = 3;    // first-order filter, weight 1/8 per ADC sample

}  // namespace fw
