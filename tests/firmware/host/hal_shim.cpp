#include "hal_shim.h"

#include "hal.h"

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
  board = fresh;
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

}  // namespace hal
