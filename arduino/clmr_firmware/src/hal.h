// Hardware abstraction: the only functions through which the firmware logic touches the
// board. hal_avr.cpp implements them on the Mega 2560; the host unit tests link a shim
// (tests/firmware/host/hal_shim.cpp) that records every call.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include "duty.h"

namespace hal {

constexpr uint32_t kCpuHz = 16000000UL;
// Host link on USART0 (the USB serial port): 1 Mbaud, exact on 16 MHz (U2X, UBRR = 1).
constexpr uint32_t kHostBaud = 1000000UL;
// ESP32 link on USART1 (Serial1's pins 18/19): 500 kbaud, exact on 16 MHz (U2X, UBRR = 3) and on the ESP32's 80 MHz APB.
constexpr uint32_t kRelayBaud = 500000UL;

constexpr uint32_t kIdleTickHz = 10000;  // idle() returns at least this often (Timer 5)

enum Channel : uint8_t { kDrive = 0, kSteer = 1 };

void begin();                          // pins, timers, interrupts, serial ports, ADC
uint32_t micros();
void set_pwm_period(uint16_t period_ticks);   // stops, re-tops and restarts the PWM timer
void set_bridge(Channel ch, const BridgeOutput& out);
void fold_encoders();                  // call every loop: moves the interrupts' 16-bit deltas into the counts
void read_encoders(int32_t counts[2], uint16_t errors[2]);  // counts and invalid transitions since reset
bool poll_adc();                       // advances the battery / pot conversions; true: new battery sample
uint16_t battery_mv();
uint16_t steer_sensor_raw();           // 0xFFFF when no potentiometer is fitted
bool estop_input();                    // true while the e-stop loop is open
bool reset_button();                   // true while the reset push-button is pressed (raw level)
uint8_t eeprom_read(uint16_t addr);    // one EEPROM byte
void eeprom_update(uint16_t addr, uint8_t value);  // written only if it differs
void status_led(bool on);
int host_read();                       // next received byte, or -1
bool host_write(const uint8_t* data, size_t n);   // false (nothing sent) when the TX buffer lacks room
bool relay_write(const uint8_t* data, size_t n);  // same on the ESP32 link
uint16_t rx_overruns();                // host bytes lost before the decoder since boot (wraps)
void kick_hw_watchdog();
void idle();                           // sleep (idle mode) until the next interrupt
uint8_t reset_flags();                 // MCUSR at boot (bit 3 = watchdog reset)

// I2C master (the TWI at 400 kHz on pins 20/21: the IMU): one transaction at a time, driven by
// its interrupt: ntx bytes written to the 7-bit address addr, then (a repeated start) nrx read.
enum I2cState : uint8_t { kI2cIdle, kI2cBusy, kI2cDone, kI2cNack, kI2cError };
constexpr uint8_t kI2cMaxBytes = 16;
constexpr uint32_t kI2cHz = 400000UL;
bool i2c_start(uint8_t addr, const uint8_t* tx, uint8_t ntx, uint8_t nrx);  // false: busy, or too long
I2cState i2c_state();
const uint8_t* i2c_rx();               // the nrx bytes read, once kI2cDone
void i2c_abort();                      // a hung transaction given up: the TWI reset, the bus released

}  // namespace hal
