// Host shim of hal.h: the board's state as plain variables that a test sets and inspects.
#pragma once

#include <stddef.h>
#include <stdint.h>

#include <vector>

#include "duty.h"

namespace shim {

struct Board {
  uint32_t now_us = 0;
  BridgeOutput bridge[2] = {{0, false, false}, {0, false, false}};
  uint16_t period_ticks = 0;
  unsigned bridge_writes = 0;
  int32_t counts[2] = {0, 0};
  uint16_t enc_errors[2] = {0, 0};
  uint16_t battery_mv = 12000;
  uint16_t steer_raw = 512;
  bool estop_open = false;
  bool reset_button = false;      // pressed
  uint8_t eeprom[16] = {0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF,
                        0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF};  // erased
  unsigned eeprom_writes = 0;
  bool led = false;
  std::vector<uint8_t> rx;        // bytes the host sent, not yet read
  size_t rx_pos = 0;
  uint16_t rx_overruns = 0;       // bytes lost before the firmware saw them, since boot
  std::vector<uint8_t> tx;        // bytes the firmware sent to the host
  size_t tx_room = 1u << 20;      // bytes host_write() may still take
  std::vector<uint8_t> relay;     // bytes sent to the ESP32
  size_t relay_room = 1u << 20;
  unsigned wdt_kicks = 0;
  uint8_t mcusr = 1;
  // the IMU on I2C (imu_regs.h's register file): not fitted unless a test fits it
  bool imu_fitted = false;
  bool imu_hang = false;          // a transaction never ends (a bus held low)
  uint8_t imu_regs[128] = {0};
  unsigned imu_reads = 0;         // burst reads of its data registers
  int i2c_state = 0;              // hal::I2cState of the last transaction
  uint8_t i2c_rx[16] = {0};
};
void fit_imu(uint8_t who_am_i = 0x68);  // a part that answers, asleep as after power-up
void imu_set(int16_t gyro_z, int16_t accel_x, int16_t accel_y);  // its output registers

extern Board board;
void reset();  // a fresh board
void power_cycle();  // the MCU restarts: a fresh board but for the EEPROM and the input levels

}  // namespace shim
