// The Config in force: clamping a received Config to the firmware's limits.
#pragma once

#include "protocol/clmr_protocol.h"

namespace proto = clmr::proto;

// The configuration at reset: the message table's defaults.
proto::Config boot_config();

// What the firmware applies for a received Config; returns the ConfigResult (OK, CLAMPED or
// REJECTED: zero counts per revolution; then `applied` is left unchanged).
uint8_t clamp_config(const proto::Config& in, proto::Config& applied);
