// The Mega 2560 implementation of hal.h: Timer 4 fast PWM, INT0/1/4/5 quadrature, ADC,
// USART0 (host) and USART1 (ESP32) through uart.h, the AVR hardware watchdog.
#include <Arduino.h>
#include <stddef.h>
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "hal.h"
#include "pins.h"
#include "quadrature.h"
#include "uart.h"

namespace {

volatile QuadDecoder g_enc[2];
QuadCount g_count[2];
uint16_t period_ticks_;  // Timer 4 period (TOP + 1)
uint16_t g_adc[2];
uint8_t g_adc_ch;

}  // namespace

// MCUSR is read (and cleared, and the watchdog stopped) before the C runtime starts: a
// watchdog reset leaves the watchdog running at its shortest timeout.
uint8_t g_mcusr __attribute__((section(".noinit")));
extern "C" void clmr_read_mcusr() __attribute__((naked, used, section(".init3")));
extern "C" void clmr_read_mcusr() {
  g_mcusr = MCUSR;
  MCUSR = 0;
  wdt_disable();
}

// B sits one bit above A on its port, so two bits of PINx are the decoder's state (B << 1) | A.
static_assert(CLMR_BIT_DRIVE_ENC_A == 4 && CLMR_BIT_DRIVE_ENC_B == 5, "the drive handler swaps PINE's nibbles");
static_assert(CLMR_BIT_STEER_ENC_A == 0 && CLMR_BIT_STEER_ENC_B == 1, "the steering handler masks PIND bits 0-1");
static_assert(sizeof(QuadDecoder) == 4 && offsetof(QuadDecoder, delta) == 1 && offsetof(QuadDecoder, errors) == 3,
              "the handlers' assembly addresses QuadDecoder's fields");

// quad_update() (quadrature.h) in assembly: 5 registers saved instead of 14, about 45 cycles
// from the vector to reti instead of ~140, for twice the edge rate. r1 is not assumed zero.
#define CLMR_QUAD_ISR(vector, pin_reg, to_state, decoder)                                      \
  ISR(vector, ISR_NAKED) {                                                                      \
    asm volatile(                                                                               \
        "push r24\n\t"                                                                         \
        "in   r24, __SREG__\n\t"                                                               \
        "push r24\n\t"                                                                         \
        "push r25\n\t"                                                                         \
        "push r30\n\t"                                                                         \
        "push r31\n\t"                                                                         \
        "in   r25, %[pin]\n\t" to_state                                                         \
        "lds  r30, %[index]\n\t"                                                               \
        "or   r30, r25\n\t"          /* table index (prev << 2) | next */                       \
        "lsl  r25\n\t"                                                                         \
        "lsl  r25\n\t"                                                                         \
        "sts  %[index], r25\n\t"     /* index = next << 2 */                                    \
        "ldi  r31, 0\n\t"                                                                      \
        "subi r30, lo8(-(kQuadStep))\n\t"                                                      \
        "sbci r31, hi8(-(kQuadStep))\n\t"                                                      \
        "ld   r24, Z\n\t"            /* step: -1, 0, +1, or 2 = invalid */                      \
        "cpi  r24, 2\n\t"                                                                      \
        "breq 1f\n\t"                                                                          \
        "lds  r30, %[delta]\n\t"                                                               \
        "lds  r31, %[delta]+1\n\t"                                                             \
        "clr  r25\n\t"                                                                         \
        "sbrc r24, 7\n\t"                                                                      \
        "com  r25\n\t"               /* sign extension of the step */                           \
        "add  r30, r24\n\t"                                                                    \
        "adc  r31, r25\n\t"                                                                    \
        "sts  %[delta]+1, r31\n\t"                                                             \
        "sts  %[delta], r30\n\t"                                                               \
        "rjmp 2f\n\t"                                                                          \
        "1: lds r24, %[errors]\n\t"                                                            \
        "inc  r24\n\t"                                                                         \
        "sts  %[errors], r24\n\t"                                                              \
        "2: pop r31\n\t"                                                                       \
        "pop  r30\n\t"                                                                         \
        "pop  r25\n\t"                                                                         \
        "pop  r24\n\t"                                                                         \
        "out  __SREG__, r24\n\t"                                                               \
        "pop  r24\n\t"                                                                         \
        "reti\n\t" ::[pin] "I"(_SFR_IO_ADDR(pin_reg)),                                          \
        [index] "i"(&decoder.index), [delta] "i"(&decoder.delta), [errors] "i"(&decoder.errors),  \
        [tab] "i"(kQuadStep));                                                                  \
  }

// Drive encoder: A = INT4 (PE4), B = INT5 (PE5), any edge; swap moves bits 4-5 to 0-1
CLMR_QUAD_ISR(INT4_vect, PINE, "swap r25\n\tandi r25, 3\n\t", g_enc[hal::kDrive])
ISR(INT5_vect, ISR_ALIASOF(INT4_vect));

// Steering encoder: A = INT0 (PD0), B = INT1 (PD1), any edge
CLMR_QUAD_ISR(INT0_vect, PIND, "andi r25, 3\n\t", g_enc[hal::kSteer])
ISR(INT1_vect, ISR_ALIASOF(INT0_vect));

// The idle tick: Timer 5 in CTC mode wakes the CPU from idle sleep every 100 us, so that the
// watchdog and the feedback schedule are checked at least that often while nothing else happens.
EMPTY_INTERRUPT(TIMER5_COMPA_vect);

namespace hal {

void begin() {
  pinMode(CLMR_PIN_DRIVE_EN, OUTPUT);
  pinMode(CLMR_PIN_STEER_EN, OUTPUT);
  digitalWrite(CLMR_PIN_DRIVE_EN, LOW);
  digitalWrite(CLMR_PIN_STEER_EN, LOW);
  pinMode(CLMR_PIN_DRIVE_DIR, OUTPUT);
  pinMode(CLMR_PIN_STEER_DIR, OUTPUT);
  pinMode(CLMR_PIN_DRIVE_PWM, OUTPUT);
  pinMode(CLMR_PIN_STEER_PWM, OUTPUT);
  digitalWrite(CLMR_PIN_DRIVE_PWM, LOW);
  digitalWrite(CLMR_PIN_STEER_PWM, LOW);
  pinMode(CLMR_PIN_ESTOP, INPUT_PULLUP);
  pinMode(CLMR_PIN_RESET_BUTTON, INPUT_PULLUP);
  pinMode(CLMR_PIN_STATUS_LED, OUTPUT);
  pinMode(CLMR_PIN_DRIVE_ENC_A, INPUT_PULLUP);
  pinMode(CLMR_PIN_DRIVE_ENC_B, INPUT_PULLUP);
  pinMode(CLMR_PIN_STEER_ENC_A, INPUT_PULLUP);
  pinMode(CLMR_PIN_STEER_ENC_B, INPUT_PULLUP);

  set_pwm_period(pwm_timing(kCpuHz, 20000).period_ticks);

  g_count[kDrive] = QuadCount{0, 0};
  g_count[kSteer] = QuadCount{0, 0};
  quad_reset(g_enc[kDrive], (uint8_t)((PINE >> CLMR_BIT_DRIVE_ENC_A) & 3));
  quad_reset(g_enc[kSteer], (uint8_t)((PIND >> CLMR_BIT_STEER_ENC_A) & 3));
  EICRA = _BV(ISC00) | _BV(ISC10);  // INT0, INT1: any logical change
  EICRB = _BV(ISC40) | _BV(ISC50);  // INT4, INT5: any logical change
  EIFR = _BV(INTF0) | _BV(INTF1) | _BV(INTF4) | _BV(INTF5);
  EIMSK |= _BV(INT0) | _BV(INT1) | _BV(INT4) | _BV(INT5);

  // ADC: AVcc reference, prescaler 128 (125 kHz), free-running round robin in poll_adc()
  g_adc_ch = 0;
  ADMUX = _BV(REFS0) | CLMR_ADC_BATTERY;
  ADCSRB = 0;
  ADCSRA = _BV(ADEN) | _BV(ADSC) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0);

  TCCR5A = 0;
  TCCR5B = _BV(WGM52) | _BV(CS51);  // CTC, prescaler 8: 2 MHz
  OCR5A = (uint16_t)(kCpuHz / 8 / kIdleTickHz - 1);
  TIMSK5 = _BV(OCIE5A);
  set_sleep_mode(SLEEP_MODE_IDLE);

  uart::begin_host(kHostBaud);
  uart::begin_relay(kRelayBaud);
  wdt_enable(WDTO_250MS);
}

uint32_t micros() { return ::micros(); }

void set_pwm_period(uint16_t period_ticks) {
  // Timer 4, mode 14 (fast PWM, TOP = ICR4), prescaler 1. ICR4 is not double-buffered:
  // stop the timer and restart from 0 so the counter never runs past a lowered TOP.
  period_ticks_ = period_ticks;
  TCCR4B = 0;
  TCCR4A = _BV(WGM41);  // outputs disconnected until set_bridge() gives a non-zero duty
  PORTH &= (uint8_t)~(_BV(CLMR_BIT_DRIVE_PWM) | _BV(CLMR_BIT_STEER_PWM));
  TCNT4 = 0;
  ICR4 = period_ticks - 1;
  OCR4A = 0;
  OCR4B = 0;
  TCCR4B = _BV(WGM43) | _BV(WGM42) | _BV(CS40);
}

void set_bridge(Channel ch, const BridgeOutput& out) {
  const uint8_t com = ch == kDrive ? _BV(COM4A1) : _BV(COM4B1);
  const uint8_t pwm_bit = ch == kDrive ? _BV(CLMR_BIT_DRIVE_PWM) : _BV(CLMR_BIT_STEER_PWM);
  const uint8_t dir_bit = ch == kDrive ? _BV(CLMR_BIT_DRIVE_DIR) : _BV(CLMR_BIT_STEER_DIR);
  const uint8_t en_bit = ch == kDrive ? _BV(CLMR_BIT_DRIVE_EN) : _BV(CLMR_BIT_STEER_EN);
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
    if (out.high_ticks == 0 || out.high_ticks >= period_ticks_) {
      // 0 % and 100 %: the pin held by PORTH, the timer disconnected (a zero compare would
      // still leave a 1-tick spike; a compare at TOP is constant high on silicon, not in simavr)
      TCCR4A &= (uint8_t)~com;
      if (out.high_ticks) PORTH |= pwm_bit;
      else PORTH &= (uint8_t)~pwm_bit;
    } else {
      const uint16_t ocr = out.high_ticks - 1;  // non-inverting fast PWM: high for OCR + 1 ticks
      if (ch == kDrive) OCR4A = ocr;
      else OCR4B = ocr;
      TCCR4A |= com;
    }
    if (out.reverse) PORTA &= (uint8_t)~dir_bit;
    else PORTA |= dir_bit;
    if (out.enable) PORTA |= en_bit;
    else PORTA &= (uint8_t)~en_bit;
  }
}

void fold_encoders() {
  for (uint8_t i = 0; i < 2; ++i) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { quad_fold(g_enc[i], g_count[i]); }
  }
}

void read_encoders(int32_t counts[2], uint16_t errors[2]) {
  fold_encoders();
  for (uint8_t i = 0; i < 2; ++i) {
    counts[i] = g_count[i].count;
    errors[i] = g_count[i].errors;
  }
}

bool poll_adc() {
  if (ADCSRA & _BV(ADSC)) return false;  // conversion running (104 us each)
  const uint8_t done = g_adc_ch;
  g_adc[done] = ADC;
  g_adc_ch ^= 1;
  ADMUX = _BV(REFS0) | (g_adc_ch ? CLMR_ADC_STEER_POT : CLMR_ADC_BATTERY);
  ADCSRA |= _BV(ADSC);
  return done == 0;
}

uint16_t battery_mv() {
  // V_adc = ADC * ref / counts mV; V_bat = V_adc * divider
  return (uint16_t)(((uint32_t)g_adc[0] * (uint32_t)CLMR_ADC_REF_MV * CLMR_BATTERY_DIVIDER_X10) /
                    ((uint32_t)CLMR_ADC_COUNTS * 10UL));
}

uint16_t steer_sensor_raw() { return CLMR_HAS_STEER_POT ? g_adc[1] : 0xFFFF; }

bool estop_input() { return (PINA & _BV(CLMR_BIT_ESTOP)) != 0; }

bool reset_button() { return (PINA & _BV(CLMR_BIT_RESET_BUTTON)) == 0; }

uint8_t eeprom_read(uint16_t addr) { return eeprom_read_byte((const uint8_t*)addr); }

// waits for a write in progress (3.4 ms), starts this one and returns: the latch changes at most
// once per reset settle time (fw_config.h), so it never waits in practice
void eeprom_update(uint16_t addr, uint8_t value) { eeprom_update_byte((uint8_t*)addr, value); }

void status_led(bool on) { digitalWrite(CLMR_PIN_STATUS_LED, on ? HIGH : LOW); }

int host_read() { return uart::host_read(); }
bool host_write(const uint8_t* data, size_t n) { return uart::host_write(data, n); }
bool relay_write(const uint8_t* data, size_t n) { return uart::relay_write(data, n); }
uint16_t rx_overruns() { return uart::host_overruns(); }

void kick_hw_watchdog() { wdt_reset(); }

void idle() {
  // Any interrupt wakes the CPU: a received byte, an encoder edge, the tick, Timer 0 (millis).
  // One that fires between the caller's last check and the sleep is served before it; its work
  // then waits for the next wake (at most one tick).
  sleep_enable();
  sleep_cpu();
  sleep_disable();
}

uint8_t reset_flags() { return g_mcusr; }

}  // namespace hal
