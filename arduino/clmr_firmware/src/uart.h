// Interrupt-driven USART0 (host) and USART1 (ESP32) with 256-byte rings, in place of the core's
// HardwareSerial: a frame is queued with one copy and all-or-nothing (HardwareSerial's write()
// costs ~200 cycles a byte and blocks on a full ring), and a receive overrun is reported.
// The firmware never references Serial/Serial1, so the core's USART handlers are not linked.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace uart {

constexpr uint16_t kRingBytes = 256;  // indices are uint8_t and wrap by themselves; one slot stays free

void begin_host(uint32_t baud);      // USART0: RX + TX, 8N1, double speed
void begin_relay(uint32_t baud);     // USART1: TX only, 8N1, double speed
int host_read();                     // next received byte, or -1
bool host_write(const uint8_t* data, size_t n);   // queued whole, or nothing (false)
bool relay_write(const uint8_t* data, size_t n);
uint16_t host_overruns();            // bytes lost since boot (ring full or DOR0), wraps at 2^16

}  // namespace uart
