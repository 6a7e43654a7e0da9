// The Mega 2560 implementation of hal.h: Timer 4 fast PWM, INT0/1/4/5 quadrature, ADC,
// Serial (host) and Serial1 (ESP32), the AVR hardware watchdog.
#include <Arduino.h>
#include <avr/interrupt.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "hal.h"
#include "pins.h"
#include "quadrature.h"

namespace {

volatile QuadDecoder g_enc[2];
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

// B sits one bit above A on its port, so (PINx >> bit_A) & 3 is the decoder's state (B << 1) | A.
static_assert(CLMR_BIT_DRIVE_ENC_B == CLMR_BIT_DRIVE_ENC_A + 1, "drive encoder B must follow A");
static_assert(CLMR_BIT_STEER_ENC_B == CLMR_BIT_STEER_ENC_A + 1, "steering encoder B must follow A");

// Drive encoder: A = INT4 (PE4), B = INT5 (PE5), any edge
ISR(INT4_vect) { quad_update(g_enc[hal::kDrive], (uint8_t)((PINE >> CLMR_BIT_DRIVE_ENC_A) & 3)); }
ISR(INT5_vect, ISR_ALIASOF(INT4_vect));

// Steering encoder: A = INT0 (PD0), B = INT1 (PD1), any edge
ISR(INT0_vect) { quad_update(g_enc[hal::kSteer], (uint8_t)((PIND >> CLMR_BIT_STEER_ENC_A) & 3)); }
ISR(INT1_vect, ISR_ALIASOF(INT0_vect));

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
  pinMode(CLMR_PIN_STATUS_LED, OUTPUT);
  pinMode(CLMR_PIN_DRIVE_ENC_A, INPUT_PULLUP);
  pinMode(CLMR_PIN_DRIVE_ENC_B, INPUT_PULLUP);
  pinMode(CLMR_PIN_STEER_ENC_A, INPUT_PULLUP);
  pinMode(CLMR_PIN_STEER_ENC_B, INPUT_PULLUP);

  set_pwm_period(pwm_period_ticks(kCpuHz, 20000));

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

  Serial.begin(kHostBaud);
  Serial1.begin(kRelayBaud);
  wdt_enable(WDTO_250MS);
}

uint32_t micros() { return ::micros(); }

void set_pwm_period(uint16_t period_ticks) {
  // Timer 4, mode 14 (fast PWM, TOP = ICR4), prescaler 1. ICR4 is not double-buffered:
  // stop the timer and restart from 0 so the counter never runs past a lowered TOP.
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
    if (out.high_ticks == 0) {
      TCCR4A &= (uint8_t)~com;  // disconnect: a zero compare would still leave a 1-tick spike
      PORTH &= (uint8_t)~pwm_bit;
    } else {
      uint16_t ocr = out.high_ticks - 1;  // non-inverting fast PWM: high for OCR + 1 ticks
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

void read_encoders(int32_t counts[2], uint16_t errors[2]) {
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
    for (uint8_t i = 0; i < 2; ++i) {
      counts[i] = g_enc[i].count;
      errors[i] = g_enc[i].errors;
    }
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
  // V_adc = ADC * 5000 / 1024 mV; V_bat = V_adc * divider
  return (uint16_t)(((uint32_t)g_adc[0] * 5000UL * CLMR_BATTERY_DIVIDER_X10) / (1024UL * 10UL));
}

uint16_t steer_sensor_raw() { return CLMR_HAS_STEER_POT ? g_adc[1] : 0xFFFF; }

bool estop_input() { return (PINA & _BV(CLMR_BIT_ESTOP)) != 0; }

void status_led(bool on) { digitalWrite(CLMR_PIN_STATUS_LED, on ? HIGH : LOW); }

int host_read() { return Serial.read(); }

namespace {
// HardwareSerial::write() blocks when its 64-byte ring is full; check the room first. An idle
// port takes one byte straight into UDR, so a 64-byte frame fits a 63-byte free ring.
bool write_if_room(HardwareSerial& port, const uint8_t* data, size_t n) {
  if ((size_t)port.availableForWrite() + 1 < n) return false;
  port.write(data, n);
  return true;
}
}  // namespace

bool host_write(const uint8_t* data, size_t n) { return write_if_room(Serial, data, n); }
bool relay_write(const uint8_t* data, size_t n) { return write_if_room(Serial1, data, n); }

void kick_hw_watchdog() { wdt_reset(); }

uint8_t reset_flags() { return g_mcusr; }

}  // namespace hal
