#include "app.h"

#include "duty.h"
#include "fw_config.h"
#include "hal.h"
#include "pins.h"

namespace {

uint32_t rejected_frames(const proto::Stats& s) {
  return s.crc_errors + s.framing_errors + s.unknown_type + s.bad_length + s.version_mismatch + s.bad_value;
}

// t has reached (or passed) deadline, on the wrapping 32-bit microsecond clock
bool reached(uint32_t t, uint32_t deadline) { return (int32_t)(t - deadline) >= 0; }

}  // namespace

void Firmware::begin(uint32_t now_us) {
  config_ = boot_config();
  watchdog_.set_timeout_ms(config_.watchdog_ms);
  pwm_ = pwm_timing(hal::kCpuHz, config_.pwm_hz);
  hal::set_pwm_period(pwm_.period_ticks);
  // the latch as it was before the reset (EEPROM): a reset never clears an e-stop
  estop_ = hal::eeprom_read(fw::kEstopLatchEepromAddr) == fw::kEstopLatchMagic;
  closed_since_us_ = now_us;  // a closed loop counts as closed from boot on
  button_raw_ = hal::reset_button();  // held at boot: counts from boot on, as a press
  button_since_us_ = now_us;
  apply_outputs();
  next_feedback_us_ = now_us + config_.feedback_period_us;
  // the IMU's probe and configuration before the boot Hello tells whether it is fitted: a few
  // transactions (under 1 ms; at most one timeout each if the bus hangs)
  imu_.begin(now_us);
  for (uint16_t k = 0; k < 1000 && imu_.starting(); ++k) {
    const uint8_t f = imu_.poll(hal::micros());
    if (f) raise_fault(proto::FaultCode::IMU, f, hal::micros());
  }
  send_hello();
  log(proto::LogLevel::INFO, proto::LogCode::BOOT, hal::reset_flags());
  check_estop(now_us);  // a loop open at boot: the e-stop is latched from the start
}

// ------------------------------------------------------------------ receive

void Firmware::on_byte(uint8_t b, uint32_t now_us) {
  if (decoder_.feed(b)) handle(decoder_.message(), now_us);
  else if (b == 0) check_rx_errors(now_us);
}

void Firmware::handle(const proto::Message& m, uint32_t now_us) {
  switch (m.type) {
    case proto::MSG_HELLO: on_hello(m.hello, now_us); break;
    case proto::MSG_COMMAND: on_command(m.command, now_us); break;
    case proto::MSG_CONFIG: on_config(m.config, now_us); break;
    case proto::MSG_PING: {
      proto::Pong p;
      p.host_time_us = m.ping.host_time_us;
      p.mcu_time_us = now_us;
      send(p);
      break;
    }
    case proto::MSG_TELEMETRY_STATE:
    case proto::MSG_TELEMETRY_CONTROL: relay(); break;
#ifdef CLMR_TEST_HANG
    case proto::MSG_LOG:  // test-only build: a host Log with code 0xFFFF hangs the loop (no WDT kick)
      if (m.log.code == 0xFFFF) for (;;) {}
      break;
#endif
    default: break;  // valid but not for the MCU (our own message types echoed back): ignored
  }
}

void Firmware::check_rx_errors(uint32_t now_us) {
  const uint32_t rejected = rejected_frames(decoder_.stats);
  if (rejected != rx_rejected_seen_) {
    raise_fault(proto::FaultCode::RX_FRAME, rejected - rx_rejected_seen_, now_us);
    rx_rejected_seen_ = rejected;
  }
}

void Firmware::on_hello(const proto::Hello& h, uint32_t now_us) {
  if (h.protocol_version != proto::PROTOCOL_VERSION) {
    host_seen_ = false;
    disarm();
    raise_fault(proto::FaultCode::VERSION, h.protocol_version, now_us);
    send_hello();
    return;
  }
  host_seen_ = true;
  faults_ = 0;
  prev_enable_ = false;     // a new session: its first ENABLE is an arming edge
  prev_reset_ = false;      // and its first RESET a reset edge
  have_cmd_seq_ = false;    // and its command numbering starts afresh
  rx_rejected_seen_ = rejected_frames(decoder_.stats);
  send_hello();
  log(proto::LogLevel::INFO, proto::LogCode::HELLO, h.protocol_version);
}

void Firmware::on_command(const proto::Command& c, uint32_t now_us) {
  if (faults_ & proto::Faults::VERSION) return;  // PROTOCOL.md 5: after an incompatible Hello, ignored
  // Sequence check: only a newer command counts (serial-number arithmetic on the u16 seq).
  if (have_cmd_seq_ && (int16_t)(c.seq - last_cmd_seq_) <= 0) {
    raise_fault(proto::FaultCode::BAD_COMMAND, c.seq, now_us);
    return;
  }
  have_cmd_seq_ = true;
  last_cmd_seq_ = c.seq;
  watchdog_.feed(now_us);
  const bool estop_cmd = c.flags & proto::CommandFlags::ESTOP;
  const bool enable = c.flags & proto::CommandFlags::ENABLE;
  const bool reset = c.flags & proto::CommandFlags::RESET;
  const bool reset_edge = reset && !prev_reset_;  // consumed whether honoured or not
  prev_reset_ = reset;
  if (estop_cmd) {
    latch_estop();
    if (reset_edge) log(proto::LogLevel::WARNING, proto::LogCode::RESET_REFUSED, proto::ResetRefusal::WITH_ESTOP);
  } else {
    if (reset_edge && estop_) reset_request(proto::ResetSource::HOST, now_us);
    if (!enable) {
      disarm();
    } else if (!reset && !armed_ && !prev_enable_ && !estop_ && host_seen_ && !undervoltage_ &&
               !(faults_ & proto::Faults::VERSION)) {
      arm();  // a Command with RESET is never an arming edge (RESET | ENABLE counts as ENABLE held)
    }
  }
  prev_enable_ = enable && !estop_cmd;
  brake_ = c.flags & proto::CommandFlags::BRAKE;
  drive_duty_ = c.drive_duty;  // in range: the decoder checked the table's limits
  steer_duty_ = c.steer_duty;
  apply_outputs();
}

void Firmware::on_config(const proto::Config& c, uint32_t now_us) {
  if (armed_) {
    send_ack(proto::ConfigResult::BUSY);
    return;
  }
  proto::Config applied = config_;
  const uint8_t result = clamp_config(c, applied);
  if (result == proto::ConfigResult::REJECTED) {
    raise_fault(proto::FaultCode::CONFIG_REJECTED, 0, now_us);
    send_ack(result);
    return;
  }
  const bool period_changed = applied.feedback_period_us != config_.feedback_period_us;
  const bool pwm_changed = applied.pwm_hz != config_.pwm_hz;
  config_ = applied;
  configured_ = true;
  watchdog_.set_timeout_ms(config_.watchdog_ms);
  if (pwm_changed) {
    pwm_ = pwm_timing(hal::kCpuHz, config_.pwm_hz);
    hal::set_pwm_period(pwm_.period_ticks);
    apply_outputs();
  }
  if (period_changed) next_feedback_us_ = now_us + config_.feedback_period_us;
  send_ack(result);
  log(proto::LogLevel::INFO, proto::LogCode::CONFIG_APPLIED, result);
}

void Firmware::relay() {
  if (!config_.telemetry_relay) return;
  uint8_t buf[proto::MAX_FRAME_BYTES];
  const uint8_t n = decoder_.frameLength();
  memcpy(buf, decoder_.frame(), n);
  buf[n] = 0;
  if (!hal::relay_write(buf, n + 1u)) {
    ++relay_dropped_;
    raise_fault(proto::FaultCode::RELAY_OVERFLOW, relay_dropped_, hal::micros());
  }
}

// ------------------------------------------------------------------ time-driven

void Firmware::poll(uint32_t now_us) {
  const uint16_t overruns = hal::rx_overruns();
  if (overruns != rx_overruns_seen_) {  // detail: host bytes lost since the last check
    raise_fault(proto::FaultCode::RX_OVERRUN, (uint16_t)(overruns - rx_overruns_seen_), now_us);
    rx_overruns_seen_ = overruns;
  }
  check_inputs(now_us);
  const uint32_t quiet = config_.feedback_period_us / 2 < fw::kImuQuietUs ? config_.feedback_period_us / 2
                                                                          : fw::kImuQuietUs;
  const bool feedback_soon = (int32_t)(next_feedback_us_ - now_us) < (int32_t)quiet;
  const uint8_t imu_fault = imu_.poll(now_us, !feedback_soon);
  if (imu_fault) raise_fault(proto::FaultCode::IMU, imu_fault, now_us);  // reported, never disarms
  if (watchdog_.poll_trip(now_us) && armed_) {
    watchdog_tripped_ = true;
    prev_enable_ = true;  // re-arming needs a Command without ENABLE first
    disarm();
    // detail: us since the last accepted Command (>= watchdog_ms * 1000; more = a late check)
    raise_fault(proto::FaultCode::WATCHDOG, now_us - watchdog_.last_feed_us(), now_us);
  }
  if (reached(now_us, next_feedback_us_)) {
    next_feedback_us_ += config_.feedback_period_us;
    if (reached(now_us, next_feedback_us_)) {  // a whole period late: skip it, keep the grid
      const uint32_t late = now_us - next_feedback_us_;
      const uint32_t missed = late / config_.feedback_period_us + 1;
      next_feedback_us_ += missed * config_.feedback_period_us;
      feedback_overruns_ += missed;
      raise_fault(proto::FaultCode::LOOP_OVERRUN, missed, now_us);
    }
    send_feedback(now_us);
  }
}

void Firmware::check_estop(uint32_t now_us) {
  const bool open = hal::estop_input();
  if (open) {
    if (!estop_input_) {  // latched: closing the loop again never clears it (only a reset request)
      latch_estop();
      raise_fault(proto::FaultCode::ESTOP_INPUT, 0, now_us);
    }
    input_settled_ = false;
  } else {
    if (estop_input_) closed_since_us_ = now_us;  // closing seen now: the settle time starts
    // held once reached (the unsigned difference would wrap after 71 min)
    if ((uint32_t)(now_us - closed_since_us_) >= (uint32_t)fw::kResetClosedMs * 1000UL) input_settled_ = true;
  }
  estop_input_ = open;
}

void Firmware::check_reset_button(uint32_t now_us) {
  const bool raw = hal::reset_button();
  if (raw != button_raw_) {  // a bounce or a new level: the debounce time starts again
    button_raw_ = raw;
    button_raw_ = hal::reset_button();  // held at boot: counts from boot on, as a press
  button_since_us_ = now_us;
  } else if (raw != button_pressed_ &&
             (uint32_t)(now_us - button_since_us_) >= (uint32_t)fw::kResetButtonDebounceMs * 1000UL) {
    button_pressed_ = raw;
    if (raw && estop_) reset_request(proto::ResetSource::BUTTON, now_us);  // a press: one request
  }
}

void Firmware::reset_request(uint8_t source, uint32_t now_us) {
  uint8_t refusal = 0;
  if (estop_input_ || hal::estop_input()) {  // as last polled and as read now
    refusal = proto::ResetRefusal::INPUT_OPEN;
  } else if (!input_settled_ &&
             (uint32_t)(now_us - closed_since_us_) < (uint32_t)fw::kResetClosedMs * 1000UL) {
    refusal = proto::ResetRefusal::NOT_SETTLED;
  }
  if (refusal) {
    log(proto::LogLevel::WARNING, proto::LogCode::RESET_REFUSED, refusal);
    return;
  }
  set_estop_latch(false);
  apply_outputs();  // never drives: disarmed since the latch was set
  log(proto::LogLevel::INFO, proto::LogCode::RESET, source);
}

void Firmware::latch_estop() {
  estop_ = true;
  disarm();  // the bridges off first, then the EEPROM byte
  set_estop_latch(true);
}

void Firmware::set_estop_latch(bool latched) {
  estop_ = latched;
  const uint8_t stored = latched ? fw::kEstopLatchMagic : fw::kEepromErased;
  if (hal::eeprom_read(fw::kEstopLatchEepromAddr) != stored) hal::eeprom_update(fw::kEstopLatchEepromAddr, stored);
}

void Firmware::check_inputs(uint32_t now_us) {
  check_estop(now_us);
  if (CLMR_HAS_RESET_BUTTON) check_reset_button(now_us);

  if (!hal::poll_adc()) return;  // no new battery sample
  const uint16_t mv = hal::battery_mv();
  if (mv < fw::kBatteryAbsentMv) {  // not wired: not measured, never an undervoltage
    battery_mv_ = 0;
    battery_filt_ = 0;
  } else {
    if (battery_filt_ == 0) battery_filt_ = (uint32_t)mv << fw::kBatteryFilterShift;
    battery_filt_ += mv - (battery_filt_ >> fw::kBatteryFilterShift);  // first order: y += (x - y) / 8
    battery_mv_ = (uint16_t)(battery_filt_ >> fw::kBatteryFilterShift);
  }
  low_battery_ = battery_mv_ != 0 && battery_mv_ < fw::kLowBatteryMv;
  set_undervoltage(battery_mv_ != 0 && battery_mv_ < fw::kUndervoltageMv, now_us);
}

void Firmware::set_undervoltage(bool under, uint32_t now_us) {
  if (under == undervoltage_) return;
  undervoltage_ = under;  // before the outputs are applied: undervoltage coasts whatever BRAKE says
  if (under) {
    disarm();
    raise_fault(proto::FaultCode::UNDERVOLTAGE, battery_mv_, now_us);
  } else {
    apply_outputs();  // recovered: the BRAKE of the Command in force holds again (never drive: disarmed)
  }
}

void Firmware::send_feedback(uint32_t now_us) {
  int32_t counts[2];
  uint16_t errors[2];
  hal::read_encoders(counts, errors);
  static const uint16_t codes[2] = {proto::FaultCode::DRIVE_ENCODER, proto::FaultCode::STEER_ENCODER};
  for (uint8_t i = 0; i < 2; ++i) {
    if (errors[i] != enc_errors_seen_[i]) {
      raise_fault(codes[i], (uint16_t)(errors[i] - enc_errors_seen_[i]), now_us);
      enc_errors_seen_[i] = errors[i];
    }
  }
  proto::Feedback f;
  f.mcu_time_us = now_us;
  f.drive_count = counts[0];
  f.steer_count = counts[1];
  f.last_cmd_seq = last_cmd_seq_;
  f.battery_mv = battery_mv_;
  f.steer_sensor = hal::steer_sensor_raw();
  f.status = status();
  f.faults = faults_;
  f.rx_errors = (uint16_t)rejected_frames(decoder_.stats);
  f.rx_overruns = hal::rx_overruns();
  imu_.take(f.gyro_z, f.accel_x, f.accel_y, f.imu_samples);
  send(f);
}

// ------------------------------------------------------------------ outputs and state

void Firmware::arm() {
  armed_ = true;
  watchdog_tripped_ = false;
  faults_ = 0;
  rx_rejected_seen_ = rejected_frames(decoder_.stats);
  hal::status_led(true);
  log(proto::LogLevel::INFO, proto::LogCode::ARMED, 0);
}

void Firmware::disarm() {
  if (!armed_) {
    apply_outputs();
    return;
  }
  armed_ = false;
  apply_outputs();
  hal::status_led(false);
  log(proto::LogLevel::INFO, proto::LogCode::DISARMED, status());
}

bool Firmware::braking() const { return brake_ && !estop_ && !undervoltage_; }

// PROTOCOL.md 6: ESTOP and undervoltage coast (bridges off); BRAKE shorts the motors while the
// Command in force asks it, armed or not (so a watchdog trip keeps it); otherwise duty when armed.
void Firmware::apply_outputs() {
  const bool drive = armed_ && !estop_ && !undervoltage_;
  const bool brake = braking();
  hal::set_bridge(hal::kDrive, bridge_output(drive_duty_, pwm_, drive, brake));
  hal::set_bridge(hal::kSteer, bridge_output(steer_duty_, pwm_, drive, brake));
}

uint16_t Firmware::status() const {
  uint16_t s = 0;
  if (armed_) s |= proto::Status::ARMED;
  if (estop_) s |= proto::Status::ESTOP;
  if (watchdog_tripped_) s |= proto::Status::WATCHDOG_TRIPPED;
  if (braking()) s |= proto::Status::BRAKE;
  if (configured_) s |= proto::Status::CONFIGURED;
  if (host_seen_) s |= proto::Status::HOST_SEEN;
  if (config_.telemetry_relay) s |= proto::Status::TELEMETRY_RELAY;
  if (low_battery_) s |= proto::Status::LOW_BATTERY;
  if (hal::steer_sensor_raw() != 0xFFFF) s |= proto::Status::STEER_SENSOR;
  if (faults_) s |= proto::Status::FAULT;
  if (estop_input_) s |= proto::Status::ESTOP_INPUT;
  if (estop_ && !estop_input_ && input_settled_) s |= proto::Status::RESET_READY;
  return s;
}

void Firmware::raise_fault(uint16_t code, uint32_t detail, uint32_t now_us) {
  const uint16_t bit = (uint16_t)(1u << code);
  if (faults_ & bit) return;  // one Fault message per rising bit
  faults_ |= bit;
  proto::Fault f;
  f.code = code;
  f.detail = detail;
  f.mcu_time_us = now_us;
  send(f);
}

void Firmware::log(uint8_t level, uint16_t code, int32_t arg) {
  proto::Log l;
  l.level = level;
  l.code = code;
  l.arg = arg;
  send(l);
}

void Firmware::send_hello() {
  proto::Hello h;
  h.protocol_version = proto::PROTOCOL_VERSION;
  h.fw_major = fw::kVersionMajor;
  h.fw_minor = fw::kVersionMinor;
  h.fw_patch = fw::kVersionPatch;
  h.build_id = fw::kBuildId;
  h.capabilities = proto::Capabilities::BATTERY_SENSE | proto::Capabilities::TELEMETRY_RELAY |
                   proto::Capabilities::PING_PONG | proto::Capabilities::ESTOP_INPUT | proto::Capabilities::BRAKE |
                   (hal::steer_sensor_raw() != 0xFFFF ? proto::Capabilities::STEER_SENSOR : 0) |
                   (CLMR_HAS_RESET_BUTTON ? proto::Capabilities::RESET_BUTTON : 0) |
                   (imu_.fitted() ? proto::Capabilities::IMU : 0);
  send(h);
}

void Firmware::send_ack(uint8_t result) {
  proto::ConfigAck a;
  a.watchdog_ms = config_.watchdog_ms;
  a.feedback_period_us = config_.feedback_period_us;
  a.pwm_hz = config_.pwm_hz;
  a.drive_cpr = config_.drive_cpr;
  a.steer_cpr = config_.steer_cpr;
  a.telemetry_relay = config_.telemetry_relay;
  a.result = result;
  send(a);
}

template <typename T>
bool Firmware::send(T& m) {
  m.seq = tx_seq_++;
  uint8_t buf[proto::MAX_FRAME_BYTES];
  const size_t n = proto::encode(m, buf, sizeof buf);
  if (n == 0 || !hal::host_write(buf, n)) {
    ++tx_dropped_;
    return false;
  }
  return true;
}
