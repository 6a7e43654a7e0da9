// clmr Mega 2560 firmware: encoders, H-bridge PWM, wire protocol, watchdogs, telemetry relay.
// Board: Arduino Mega 2560. The code lives in src/ (see ../README.md); this file only runs it.
#include <Arduino.h>

#include "src/firmware.h"

void setup() { firmware_setup(); }

void loop() { firmware_loop(); }
