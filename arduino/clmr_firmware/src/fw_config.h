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

// The IMU's bursts stay off a Feedback's sampling instant: the TWI's per-byte interrupts slow the
// loop about 3x for a burst's ~0.45 ms (a Feedback due then was sampled up to 200 us late, against
// the loop's own ~50-100 us), so none starts within this long before a Feedback is due (half the
// period at the fastest rates, where a burst cannot fit between two Feedbacks anyway).
constexpr uint32_t kImuQuietUs = 600;

// Battery (mV): below kBatteryAbsentMv the sense is taken as not wired (reported 0)
constexpr uint16_t kBatteryAbsentMv = 1000;
constexpr uint16_t kLowBatteryMv = 10800;     // Status.LOW_BATTERY
constexpr uint16_t kUndervoltageMv = 9900;    // Faults.UNDERVOLTAGE, outputs off
constexpr uint8_t kBatteryFilterShift = 3;    // first-order filter, weight 1/8 per ADC sample

// E-stop reset (PROTOCOL.md 6; IEC 60204-1 10.7.3, ISO 13850 4.1.3): a reset request (a Command's
// RESET rising edge, or a press of the reset button) clears the latch only once the e-stop input
// has been seen closed continuously for this long
constexpr uint16_t kResetClosedMs = 100;
// Reset push-button (pins.h): a press is the input low and stable for this long
constexpr uint16_t kResetButtonDebounceMs = 20;
// The e-stop latch survives an MCU reset in one EEPROM byte: this value at this address is
// "latched", anything else (the erased 0xFF of a freshly flashed board included) is clear.
// Written only when the latch changes (an e-stop and its reset: two writes of 100 000).
constexpr uint16_t kEstopLatchEepromAddr = 0;
constexpr uint8_t kEstopLatchMagic = 0xA5;
constexpr uint8_t kEepromErased = 0xFF;

}  // namespace fw
