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
  // Take what was received (64 bytes at most: one whole frame), then the timed work; sleep
  // until the next interrupt when there was nothing to read. The bound keeps the e-stop input
  // and the command watchdog polled every ~1 ms whatever arrives (64 bytes of garbage take
  // about 16 000 cycles with their interrupts): a flood only overruns the receive ring
  // (Feedback.rx_overruns), never delays the poll; nothing else here waits on the host.
  uint8_t budget = 64;
  for (; budget; --budget) {
    const int c = hal::host_read();
    if (c < 0) break;
    g_firmware.on_byte((uint8_t)c, hal::micros());
  }
  g_firmware.poll(hal::micros());
  if (budget == 64) hal::idle();
}
