// The Mega 2560 implementation of hal.h: Timer 4 fast PWM, INT4/5 and PCINT4/5 quadrature, ADC,
// USART0 (host) and USART1 (ESP32) through uart.h, the TWI (the IMU), the AVR hardware watchdog.
#include <Arduino.h>
#include <stddef.h>
#include <string.h>
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/atomic.h>
#include <util/twi.h>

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

// The I2C transaction in progress (the TWI interrupt's state; the loop reads it once done)
struct I2cJob {
  uint8_t sla;              // 7-bit address << 1
  uint8_t ntx, nrx, i;      // bytes to write, to read, done in the present phase
  bool reading;             // in the read phase (after the repeated start)
  uint8_t tx[4];
  uint8_t rx[hal::kI2cMaxBytes];
};
I2cJob g_i2c;
volatile hal::I2cState g_i2c_state = hal::kI2cIdle;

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
static_assert(CLMR_BIT_STEER_ENC_A == 4 && CLMR_BIT_STEER_ENC_B == 5, "the steering handler swaps PINB's nibbles");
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

// Steering encoder: A = PCINT4 (PB4, pin 10), B = PCINT5 (PB5, pin 11), any edge of either (one
// vector; PCMSK0 enables only these two). It was on INT0/INT1 (pins 21/20) before the IMU took the
// TWI pins; the handler is the same code.
CLMR_QUAD_ISR(PCINT0_vect, PINB, "swap r25\n\tandi r25, 3\n\t", g_enc[hal::kSteer])

// The TWI, master only: each state of the transaction sets up the next (ATmega2560 datasheet 24.6).
// The work takes about 90 cycles, longer than an encoder edge may wait at the rated edge rates, so
// the vector lets them in after 8 cycles: TWIE off (TWINT stays set: written 0, it is not cleared,
// and the TWI waits with SCL held), interrupts on, then the handler proper (registers saved, reti);
// the last TWCR write of each state sets TWIE again (none after a stop).
extern "C" void __vector_twi_work() __attribute__((signal, used));
ISR(TWI_vect, ISR_NAKED) {
  asm volatile(
      "push r24\n\t"
      "ldi  r24, %[twen]\n\t"
      "sts  %[twcr], r24\n\t"
      "pop  r24\n\t"
      "sei\n\t"
      "jmp  __vector_twi_work\n\t" ::[twen] "M"(_BV(TWEN)),
      [twcr] "n"(_SFR_MEM_ADDR(TWCR)));
}
extern "C" void __vector_twi_work() {
  const uint8_t go = _BV(TWINT) | _BV(TWEN) | _BV(TWIE);
  I2cJob& j = g_i2c;
  switch (TW_STATUS) {
    case TW_START:
    case TW_REP_START:
      TWDR = j.reading ? (uint8_t)(j.sla | TW_READ) : j.sla;
      TWCR = go;
      return;
    case TW_MT_SLA_ACK:
    case TW_MT_DATA_ACK:  // (simavr 1.6 reports SLA+W acknowledged as this one)
      if (j.i < j.ntx) {
        TWDR = j.tx[j.i++];
        TWCR = go;
        return;
      }
      if (j.nrx) {
        j.reading = true;
        j.i = 0;
        TWCR = go | _BV(TWSTA);  // repeated start
        return;
      }
      break;  // written: stop
    case TW_MR_SLA_ACK:
      TWCR = j.nrx > 1 ? (uint8_t)(go | _BV(TWEA)) : go;  // ACK every byte but the last
      return;
    case TW_MR_DATA_ACK:
      j.rx[j.i++] = TWDR;
      TWCR = j.i + 1 < j.nrx ? (uint8_t)(go | _BV(TWEA)) : go;
      return;
    case TW_MR_DATA_NACK:  // the last byte
      j.rx[j.i++] = TWDR;
      break;
    case TW_MT_SLA_NACK:
    case TW_MR_SLA_NACK:
    case TW_MT_DATA_NACK:
      TWCR = _BV(TWINT) | _BV(TWEN) | _BV(TWSTO);
      g_i2c_state = hal::kI2cNack;
      return;
    default:  // arbitration lost, bus error: release the bus
      TWCR = _BV(TWINT) | _BV(TWEN) | _BV(TWSTO);
      g_i2c_state = hal::kI2cError;
      return;
  }
  TWCR = _BV(TWINT) | _BV(TWEN) | _BV(TWSTO);  // stop; no interrupt follows it
  g_i2c_state = hal::kI2cDone;
}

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
  quad_reset(g_enc[kSteer], (uint8_t)((PINB >> CLMR_BIT_STEER_ENC_A) & 3));
  EICRB = _BV(ISC40) | _BV(ISC50);  // INT4, INT5: any logical change
  EIFR = _BV(INTF4) | _BV(INTF5);
  EIMSK |= _BV(INT4) | _BV(INT5);
  PCMSK0 = _BV(PCINT4) | _BV(PCINT5);  // the steering encoder only
  PCIFR = _BV(PCIF0);
  PCICR |= _BV(PCIE0);

  // TWI: 400 kHz = F_CPU / (16 + 2 * TWBR * prescaler 1); no internal pull-ups (a 3.3 V part's
  // lines must not be pulled to 5 V: the breakout's pull-ups or a level shifter, README wiring)
  PORTD &= (uint8_t)~(_BV(CLMR_BIT_IMU_SCL) | _BV(CLMR_BIT_IMU_SDA));
  TWSR = 0;
  TWBR = (uint8_t)((kCpuHz / kI2cHz - 16) / 2);
  TWCR = _BV(TWEN);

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

bool i2c_start(uint8_t addr, const uint8_t* tx, uint8_t ntx, uint8_t nrx) {
  if (g_i2c_state == kI2cBusy || ntx > sizeof g_i2c.tx || nrx > kI2cMaxBytes || (ntx == 0 && nrx == 0)) return false;
  if (TWCR & _BV(TWSTO)) return false;  // the previous stop is still going out
  g_i2c.sla = (uint8_t)(addr << 1);
  g_i2c.ntx = ntx;
  g_i2c.nrx = nrx;
  g_i2c.i = 0;
  g_i2c.reading = ntx == 0;
  memcpy(g_i2c.tx, tx, ntx);
  g_i2c_state = kI2cBusy;
  TWCR = _BV(TWINT) | _BV(TWSTA) | _BV(TWEN) | _BV(TWIE);
  return true;
}

I2cState i2c_state() { return g_i2c_state; }

const uint8_t* i2c_rx() { return g_i2c.rx; }

void i2c_abort() {
  TWCR = 0;  // the TWI off: SDA and SCL released
  TWCR = _BV(TWEN);
  g_i2c_state = kI2cError;
}

}  // namespace hal
