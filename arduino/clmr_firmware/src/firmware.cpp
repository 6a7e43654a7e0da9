#include "firmware.h"

#include "app.h"
#include "hal.h"

namespace {
Firmware g_firmware;
}

void firmware_setup() {
  hal::begin();
  g_firmware.begin(hal::micros());
}

void firmware_loop() {
  hal::kick_hw_watchdog();
  hal::fold_encoders();
  // Drain the receive buffer (64 bytes: one whole frame at most), then the timed work.
  for (uint8_t budget = 64; budget; --budget) {
    const int c = hal::host_read();
    if (c < 0) break;
    g_firmware.on_byte((uint8_t)c, hal::micros());
  }
  g_firmware.poll(hal::micros());
}
