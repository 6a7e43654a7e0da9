#include "hal_shim.h"

#include "hal.h"
#include "imu_regs.h"

#include <string.h>

namespace shim {
Board board;
void reset() { board = Board(); }
void power_cycle() {
  Board fresh;
  memcpy(fresh.eeprom, board.eeprom, sizeof fresh.eeprom);
  fresh.estop_open = board.estop_open;
  fresh.reset_button = board.reset_button;
  fresh.battery_mv = board.battery_mv;
  fresh.steer_raw = board.steer_raw;
  fresh.now_us = board.now_us;
  fresh.imu_fitted = board.imu_fitted;
  memcpy(fresh.imu_regs, board.imu_regs, sizeof fresh.imu_regs);
  board = fresh;
}
void fit_imu(uint8_t who_am_i) {
  board.imu_fitted = true;
  memset(board.imu_regs, 0, sizeof board.imu_regs);
  board.imu_regs[CLMR_IMU_WHO_AM_I] = who_am_i;
  board.imu_regs[CLMR_IMU_PWR_MGMT_1] = CLMR_IMU_PWR_SLEEP;
}
static void put16(uint8_t reg, int16_t v) {
  board.imu_regs[reg] = (uint8_t)((uint16_t)v >> 8);
  board.imu_regs[reg + 1] = (uint8_t)v;
}
void imu_set(int16_t gyro_z, int16_t accel_x, int16_t accel_y) {
  put16(CLMR_IMU_GYRO_ZOUT_H, gyro_z);
  put16(CLMR_IMU_ACCEL_XOUT_H, accel_x);
  put16(CLMR_IMU_ACCEL_YOUT_H, accel_y);
}
}  // namespace shim

using shim::board;

namespace hal {

void begin() {}
uint32_t micros() { return board.now_us; }
void set_pwm_period(uint16_t period_ticks) { board.period_ticks = period_ticks; }
void set_bridge(Channel ch, const BridgeOutput& out) {
  board.bridge[ch] = out;
  ++board.bridge_writes;
}
void fold_encoders() {}
void read_encoders(int32_t counts[2], uint16_t errors[2]) {
  for (int i = 0; i < 2; ++i) {
    counts[i] = board.counts[i];
    errors[i] = board.enc_errors[i];
  }
}
bool poll_adc() { return true; }
uint16_t battery_mv() { return board.battery_mv; }
uint16_t steer_sensor_raw() { return board.steer_raw; }
bool estop_input() { return board.estop_open; }
bool reset_button() { return board.reset_button; }
uint8_t eeprom_read(uint16_t addr) { return addr < sizeof board.eeprom ? board.eeprom[addr] : 0xFF; }
void eeprom_update(uint16_t addr, uint8_t value) {
  if (addr < sizeof board.eeprom && board.eeprom[addr] != value) {
    board.eeprom[addr] = value;
    ++board.eeprom_writes;
  }
}
void status_led(bool on) { board.led = on; }
int host_read() { return board.rx_pos < board.rx.size() ? board.rx[board.rx_pos++] : -1; }
bool host_write(const uint8_t* data, size_t n) {
  if (n > board.tx_room) return false;
  board.tx.insert(board.tx.end(), data, data + n);
  board.tx_room -= n;
  return true;
}
bool relay_write(const uint8_t* data, size_t n) {
  if (n > board.relay_room) return false;
  board.relay.insert(board.relay.end(), data, data + n);
  board.relay_room -= n;
  return true;
}
uint16_t rx_overruns() { return board.rx_overruns; }
void kick_hw_watchdog() { ++board.wdt_kicks; }
void idle() {}
uint8_t reset_flags() { return board.mcusr; }

// The part answers at once: the first byte written is the register pointer, the rest are written
// from it on, then nrx bytes are read from it on (auto-increment). The output registers change by
// one LSB of accel z per burst read while awake (a stand-in for noise: the stuck check needs it).
bool i2c_start(uint8_t addr, const uint8_t* tx, uint8_t ntx, uint8_t nrx) {
  if (board.i2c_state == kI2cBusy || nrx > kI2cMaxBytes) return false;
  if (board.imu_hang) {
    board.i2c_state = kI2cBusy;
    return true;
  }
  if (!board.imu_fitted || addr != CLMR_IMU_ADDR) {
    board.i2c_state = kI2cNack;
    return true;
  }
  uint8_t p = ntx ? tx[0] : 0;
  for (uint8_t k = 1; k < ntx; ++k) board.imu_regs[p++ & 0x7F] = tx[k];
  const bool awake = !(board.imu_regs[CLMR_IMU_PWR_MGMT_1] & CLMR_IMU_PWR_SLEEP);
  if (nrx && p == CLMR_IMU_ACCEL_XOUT_H) {
    ++board.imu_reads;
    if (awake) board.imu_regs[CLMR_IMU_ACCEL_ZOUT_H + 1] ^= 1;
  }
  for (uint8_t k = 0; k < nrx; ++k) {
    const uint8_t r = (uint8_t)((p + k) & 0x7F);
    const bool data = r >= CLMR_IMU_ACCEL_XOUT_H && r < CLMR_IMU_ACCEL_XOUT_H + CLMR_IMU_BURST_BYTES;
    board.i2c_rx[k] = data && !awake ? 0 : board.imu_regs[r];
  }
  board.i2c_state = kI2cDone;
  return true;
}
I2cState i2c_state() { return (I2cState)board.i2c_state; }
const uint8_t* i2c_rx() { return board.i2c_rx; }
void i2c_abort() { board.i2c_state = kI2cError; }

}  // namespace hal
