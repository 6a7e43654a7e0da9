// The firmware's state machine: handshake, arming, command watchdog, Config, Feedback,
// telemetry relay. Pure logic over hal.h, so the host tests run it against the shim.
//
// Semantics (protocol/flags.py; the SIL device's sim/device/firmware_model.py emulates the same):
// - Boot: disarmed, bridges off; an unsolicited Hello and a Log(BOOT, MCUSR). Feedback streams
//   every feedback period from boot on.
// - Hello: answered with ours. Compatible version: HOST_SEEN, latched faults cleared, command
//   sequence tracking restarted. Incompatible: disarm, Faults.VERSION, never arms.
// - Command: rejected (BAD_COMMAND, the watchdog is not fed) when its seq is not newer than the
//   last accepted one (a duplicate or a reordered old frame). Accepted: feeds the watchdog.
//   ESTOP disarms and latches the e-stop; a Command without ENABLE disarms; an ENABLE rising
//   edge arms (HOST_SEEN, no e-stop, no undervoltage). BRAKE shorts both motors while the Command
//   in force asks it, armed or not (passive: it cannot drive a motor); ESTOP and undervoltage
//   open the bridges (coast) whatever BRAKE says. After an incompatible Hello, Commands are ignored.
// - E-stop latch (PROTOCOL.md 6; IEC 60204-1 10.7.3, ISO 13850 4.1.3): set by ESTOP or by the
//   input loop opening (also open at boot); closing the loop, Commands without ESTOP and a Hello
//   never clear it. It survives an MCU reset (watchdog, DTR, power): one EEPROM byte, written
//   only when the latch changes, read at boot (fw_config.h: kEstopLatchMagic = latched, anything
//   else, the erased 0xFF included, clear).
// - Reset requests: a RESET rising edge (an accepted Command with RESET whose previous accepted
//   Command, since boot or the last compatible Hello, had RESET clear; a held RESET does nothing
//   more) or a press of the reset button (pins.h; low and stable for kResetButtonDebounceMs).
//   While latched, one clears the latch only if the input is closed now and has been seen closed
//   continuously for kResetClosedMs, and (RESET) the same Command has ESTOP clear:
//   Log(INFO, RESET, ResetSource); else Log(WARNING, RESET_REFUSED, ResetRefusal). A RESET edge
//   with ESTOP is always refused (WITH_ESTOP); a request while not latched does nothing. RESET
//   never arms: a Command with RESET is not an arming edge, and RESET | ENABLE counts as ENABLE
//   held, so arming needs a Command without ENABLE, then ENABLE.
// - Status.ESTOP_INPUT: the loop is open now (as last polled); Status.RESET_READY: latched and
//   the loop closed for at least kResetClosedMs (a reset request now would clear it).
// - Feedback.rx_errors: frames rejected by the decoder since boot (all its reject counters, u16);
//   rx_overruns: host bytes lost before the decoder since boot (hal::rx_overruns()).
// - Undervoltage: disarms and coasts (even under BRAKE), blocks arming; when it clears, the
//   BRAKE of the Command in force holds again.
// - Command watchdog: armed and no accepted Command for watchdog_ms: disarm (coast, or brake if
//   the Command in force asked BRAKE), WATCHDOG_TRIPPED (until the next arming), Faults.WATCHDOG
//   and one Fault(WATCHDOG, detail = us since the last accepted Command); re-arming needs a
//   Command without ENABLE first.
// - Config: only while disarmed (else BUSY); clamped to fw_config.h's limits; always acked.
// - Frame errors (CRC, framing, length, type, range, version) latch Faults.RX_FRAME.
// - IMU (imu.h): probed and configured in begin(), sampled from poll(); Capabilities.IMU when it
//   answered at boot; Feedback carries the means of its samples since the previous Feedback. Its
//   faults (no ACK, stuck, saturated, unknown part) latch Faults.IMU with Fault(IMU, ImuFault) and
//   never disarm: the motors' safety does not depend on it, the host decides (PROTOCOL.md 6).
#pragma once

#include <stdint.h>

#include "cmd_watchdog.h"
#include "duty.h"
#include "imu.h"
#include "settings.h"

// Kept out of line so that the PIL bench (bench/firmware.py) can time them by symbol.
#define CLMR_TIMED __attribute__((noinline))

class Firmware {
 public:
  void begin(uint32_t now_us);       // after hal::begin()
  CLMR_TIMED void on_byte(uint8_t b, uint32_t now_us);
  CLMR_TIMED void poll(uint32_t now_us);  // e-stop, battery, watchdog, feedback schedule

  // Observers (tests, status)
  uint16_t status() const;
  uint16_t faults() const { return faults_; }
  bool armed() const { return armed_; }
  const proto::Config& config() const { return config_; }
  const Imu& imu() const { return imu_; }
  const proto::Stats& rx_stats() const { return decoder_.stats; }
  uint32_t tx_dropped() const { return tx_dropped_; }
  uint32_t relay_dropped() const { return relay_dropped_; }
  uint32_t feedback_overruns() const { return feedback_overruns_; }
  uint16_t last_cmd_seq() const { return last_cmd_seq_; }
  bool estop_latched() const { return estop_; }

 private:
  CLMR_TIMED void handle(const proto::Message& m, uint32_t now_us);
  void on_hello(const proto::Hello& h, uint32_t now_us);
  void on_command(const proto::Command& c, uint32_t now_us);
  void on_config(const proto::Config& c, uint32_t now_us);
  void relay();
  void check_rx_errors(uint32_t now_us);
  void check_inputs(uint32_t now_us);
  void check_estop(uint32_t now_us);
  void check_reset_button(uint32_t now_us);
  void latch_estop();
  void set_estop_latch(bool latched);  // estop_, and its EEPROM byte when it changes
  void reset_request(uint8_t source, uint32_t now_us);  // ResetSource: logs RESET or RESET_REFUSED
  void set_undervoltage(bool under, uint32_t now_us);
  CLMR_TIMED void send_feedback(uint32_t now_us);
  void arm();
  void disarm();
  bool braking() const;  // the bridges' low-side brake is on
  void apply_outputs();
  void raise_fault(uint16_t code, uint32_t detail, uint32_t now_us);
  void log(uint8_t level, uint16_t code, int32_t arg);
  void send_hello();
  void send_ack(uint8_t result);
  template <typename T>
  bool send(T& m);

  proto::Decoder decoder_;
  proto::Config config_;
  CommandWatchdog watchdog_;
  Imu imu_;
  PwmTiming pwm_ = {0, 0};
  uint16_t tx_seq_ = 0;
  uint16_t last_cmd_seq_ = 0;
  bool have_cmd_seq_ = false;
  int16_t drive_duty_ = 0, steer_duty_ = 0;
  bool armed_ = false, brake_ = false, estop_ = false, estop_input_ = false;
  bool host_seen_ = false, configured_ = false, watchdog_tripped_ = false, prev_enable_ = false;
  bool undervoltage_ = false, low_battery_ = false;
  uint16_t faults_ = 0;
  uint16_t battery_mv_ = 0;
  uint32_t battery_filt_ = 0;  // mV << kBatteryFilterShift
  uint32_t rx_rejected_seen_ = 0;
  uint16_t rx_overruns_seen_ = 0;
  bool prev_reset_ = false;        // the previous accepted Command had RESET (edge detection)
  uint32_t closed_since_us_ = 0;   // the e-stop input was last seen closing (or boot)
  bool input_settled_ = false;     // closed continuously for kResetClosedMs (until it opens)
  bool button_raw_ = false, button_pressed_ = false;  // raw and debounced reset button
  uint32_t button_since_us_ = 0;   // the raw level last changed
  uint16_t enc_errors_seen_[2] = {0, 0};
  uint32_t next_feedback_us_ = 0;
  uint32_t tx_dropped_ = 0, relay_dropped_ = 0, feedback_overruns_ = 0;
};
