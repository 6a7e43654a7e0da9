#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "uart.h"

namespace {

constexpr uint8_t kMask = (uint8_t)(uart::kRingBytes - 1);
static_assert(uart::kRingBytes == 256, "the uint8_t ring indices wrap at 256");

struct Ring {
  uint8_t buf[uart::kRingBytes];
  volatile uint8_t head;  // written by the producer
  volatile uint8_t tail;  // written by the consumer
};

Ring g_rx0, g_tx0, g_tx1;
volatile uint16_t g_overruns0;  // bytes lost: the ring was full, or the USART lost one (DOR0)

// UBRR for double-speed mode: f_cpu / (8 baud) - 1 (1 Mbaud -> 1, 500 kbaud -> 3: exact at 16 MHz)
uint16_t ubrr(uint32_t baud) { return (uint16_t)((F_CPU + 4 * baud) / (8 * baud) - 1); }

bool queue(Ring& r, const uint8_t* data, size_t n) {
  const uint8_t head = r.head;
  const uint8_t room = (uint8_t)((r.tail - head - 1) & kMask);
  if (n > room) return false;
  uint8_t h = head;
  for (size_t i = 0; i < n; ++i) {
    r.buf[h] = data[i];
    h = (uint8_t)((h + 1) & kMask);
  }
  r.head = h;  // one byte store: the interrupt sees all n bytes at once
  return true;
}

}  // namespace

ISR(USART0_RX_vect) {
  const uint8_t status = UCSR0A;
  const uint8_t c = UDR0;
  const uint8_t next = (uint8_t)((g_rx0.head + 1) & kMask);
  if (status & _BV(DOR0)) ++g_overruns0;
  if (next == g_rx0.tail) {
    ++g_overruns0;
  } else {
    g_rx0.buf[g_rx0.head] = c;
    g_rx0.head = next;
  }
}

// Data register empty: the next queued byte, or stop the interrupt when the ring is empty.
inline __attribute__((always_inline)) void send_next(Ring& r, volatile uint8_t& udr, volatile uint8_t& ucsrb,
                                                     uint8_t udrie) {
  const uint8_t t = r.tail;
  if (t == r.head) {
    ucsrb &= (uint8_t)~_BV(udrie);
    return;
  }
  udr = r.buf[t];
  r.tail = (uint8_t)((t + 1) & kMask);
}

ISR(USART0_UDRE_vect) { send_next(g_tx0, UDR0, UCSR0B, UDRIE0); }
ISR(USART1_UDRE_vect) { send_next(g_tx1, UDR1, UCSR1B, UDRIE1); }

namespace uart {

// U2X before UBRR: either order works on silicon; simavr computes the bit rate when UBRR is written
// (after it, its link ran at half the rate)
void begin_host(uint32_t baud) {
  UCSR0A = _BV(U2X0);
  UBRR0 = ubrr(baud);
  UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);  // 8N1
  UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

void begin_relay(uint32_t baud) {
  UCSR1A = _BV(U2X1);
  UBRR1 = ubrr(baud);
  UCSR1C = _BV(UCSZ11) | _BV(UCSZ10);
  UCSR1B = _BV(TXEN1);
}

int host_read() {
  const uint8_t t = g_rx0.tail;
  if (t == g_rx0.head) return -1;
  const uint8_t c = g_rx0.buf[t];
  g_rx0.tail = (uint8_t)((t + 1) & kMask);
  return c;
}

bool host_write(const uint8_t* data, size_t n) {
  if (!queue(g_tx0, data, n)) return false;
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { UCSR0B |= _BV(UDRIE0); }  // UCSR0B is memory-mapped: lds/ori/sts
  return true;
}

bool relay_write(const uint8_t* data, size_t n) {
  if (!queue(g_tx1, data, n)) return false;
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { UCSR1B |= _BV(UDRIE1); }
  return true;
}

uint16_t host_overruns() {
  uint16_t n;
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { n = g_overruns0; }
  return n;
}

}  // namespace uart
