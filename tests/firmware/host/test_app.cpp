// The firmware's protocol handling, arming, watchdog and relay, through the HAL shim.
#include <stdlib.h>
#include <string.h>

#include <vector>

#include "app.h"
#include "check.h"
#include "fw_config.h"
#include "hal_shim.h"
#include "imu_regs.h"

namespace {

using shim::board;

// A frame with any header version and unchecked fields (proto::encode refuses both)
template <typename T>
std::vector<uint8_t> raw_frame(uint8_t version, const T& m) {
  uint8_t raw[proto::HEADER_BYTES + T::PAYLOAD_BYTES];
  raw[0] = version;
  raw[1] = T::TYPE;
  raw[2] = (uint8_t)m.seq;
  raw[3] = (uint8_t)(m.seq >> 8);
  proto::pack(m, raw + proto::HEADER_BYTES);
  uint8_t wire[proto::MAX_FRAME_BYTES];
  const size_t n = proto::frame_raw(raw, sizeof raw, wire, sizeof wire);
  CHECK(n > 0);
  return std::vector<uint8_t>(wire, wire + n);
}

struct Session {
  Firmware fw;
  uint16_t seq = 0;
  size_t tx_seen = 0;

  Session() {
    shim::reset();
    fw.begin(board.now_us);
  }
  // a board with the IMU fitted (who: its WHO_AM_I), booted
  explicit Session(uint8_t who) {
    shim::reset();
    shim::fit_imu(who);
    fw.begin(board.now_us);
  }

  template <typename T>
  std::vector<uint8_t> frame(T m) {
    uint8_t buf[proto::MAX_FRAME_BYTES];
    const size_t n = proto::encode(m, buf, sizeof buf);
    CHECK(n > 0);
    return std::vector<uint8_t>(buf, buf + n);
  }
  void bytes(const std::vector<uint8_t>& b) {
    for (uint8_t x : b) fw.on_byte(x, board.now_us);
  }
  template <typename T>
  void send(T m) {
    m.seq = seq++;
    bytes(frame(m));
  }
  void command(int16_t drive, int16_t steer, uint8_t flags) {
    proto::Command c;
    c.drive_duty = drive;
    c.steer_duty = steer;
    c.flags = flags;
    send(c);
  }
  void hello() {
    proto::Hello h;
    memset(&h, 0, sizeof h);
    h.protocol_version = proto::PROTOCOL_VERSION;
    send(h);
  }
  // Hello, a disabled command, then ENABLE: armed
  void arm() {
    hello();
    command(0, 0, 0);
    command(0, 0, proto::CommandFlags::ENABLE);
  }
  // Armed, then one Command of 40 % duty with these flags, replies taken: the watchdog timeout (us)
  uint32_t driving(uint8_t flags) {
    arm();
    command(4000, 4000, flags);
    replies();
    return fw.config().watchdog_ms * 1000UL;
  }
  // A disabled command then ENABLE (a rising edge): whether that armed
  bool rearm(int16_t drive) {
    command(0, 0, 0);
    command(drive, 0, proto::CommandFlags::ENABLE);
    return fw.armed();
  }
  // polls until the e-stop loop has been closed for the reset settle time (PROTOCOL.md 6)
  void settle() { advance((uint32_t)fw::kResetClosedMs * 1000UL, 500); }
  void advance(uint32_t us, uint32_t step = 100) {
    for (uint32_t t = 0; t < us; t += step) {
      board.now_us += (us - t < step) ? us - t : step;
      fw.poll(board.now_us);
    }
  }
  // Messages the firmware sent since the last call
  std::vector<proto::Message> replies() {
    proto::Decoder d;
    std::vector<proto::Message> out;
    for (size_t i = tx_seen; i < board.tx.size(); ++i)
      if (d.feed(board.tx[i])) out.push_back(d.message());
    tx_seen = board.tx.size();
    CHECK_EQ(d.stats.crc_errors + d.stats.framing_errors, 0);
    return out;
  }
  static int count(const std::vector<proto::Message>& ms, uint8_t type) {
    int n = 0;
    for (const proto::Message& m : ms) n += m.type == type;
    return n;
  }
  static const proto::Message* find(const std::vector<proto::Message>& ms, uint8_t type) {
    for (const proto::Message& m : ms)
      if (m.type == type) return &m;
    return nullptr;
  }
  bool outputs_off() const {
    return !board.bridge[0].enable && !board.bridge[1].enable && board.bridge[0].high_ticks == 0 &&
           board.bridge[1].high_ticks == 0;
  }
};

}  // namespace

TEST(boot_hello_log_and_outputs_off) {
  Session s;
  std::vector<proto::Message> r = s.replies();
  CHECK(r.size() >= 2);
  CHECK_EQ(r[0].type, proto::MSG_HELLO);
  CHECK_EQ(r[0].hello.protocol_version, proto::PROTOCOL_VERSION);
  CHECK_EQ(r[0].hello.fw_minor, fw::kVersionMinor);
  CHECK_EQ(r[1].type, proto::MSG_LOG);
  CHECK_EQ(r[1].log.code, proto::LogCode::BOOT);
  CHECK_EQ(r[1].log.arg, 1);  // MCUSR: power-on
  CHECK(s.outputs_off());
  CHECK_EQ(board.period_ticks, 800);  // 20 kHz
}

TEST(hello_answered_and_enable_edge_arms) {
  Session s;
  s.replies();
  s.hello();
  std::vector<proto::Message> r = s.replies();
  CHECK_EQ(Session::count(r, proto::MSG_HELLO), 1);
  CHECK(s.fw.status() & proto::Status::HOST_SEEN);
  s.command(2500, -5000, proto::CommandFlags::ENABLE);
  CHECK(s.fw.armed());
  CHECK(board.bridge[0].enable);
  CHECK_EQ(board.bridge[0].high_ticks, 200);
  CHECK(!board.bridge[0].reverse);
  CHECK_EQ(board.bridge[1].high_ticks, 400);
  CHECK(board.bridge[1].reverse);
  CHECK(board.led);
}

TEST(no_arming_without_hello) {
  Session s;
  CHECK(!s.rearm(3000));
  CHECK(s.outputs_off());
}

TEST(feedback_every_period_with_counts_and_seq) {
  Session s;
  s.arm();
  board.counts[0] = 123456;
  board.counts[1] = -42;
  s.replies();
  s.advance(1000000);
  std::vector<proto::Message> r = s.replies();
  CHECK_EQ(Session::count(r, proto::MSG_FEEDBACK), 100);  // 10 ms default period
  const proto::Message* f = Session::find(r, proto::MSG_FEEDBACK);
  CHECK(f != nullptr);
  if (!f) return;
  CHECK_EQ(f->feedback.drive_count, 123456);
  CHECK_EQ(f->feedback.steer_count, -42);
  CHECK_EQ(f->feedback.last_cmd_seq, s.seq - 1);
  CHECK_EQ(f->feedback.battery_mv, 12000);
  CHECK_EQ(f->feedback.steer_sensor, 512);
}

TEST(stale_and_duplicate_commands_rejected) {
  Session s;
  s.arm();
  s.command(1000, 0, proto::CommandFlags::ENABLE);
  const uint16_t last = (uint16_t)(s.seq - 1);
  s.replies();
  s.seq = last;  // a duplicate of the last one, with another duty
  s.command(9000, 0, proto::CommandFlags::ENABLE);
  s.seq = (uint16_t)(last - 10);  // an old one
  s.command(9000, 0, proto::CommandFlags::ENABLE);
  CHECK_EQ(board.bridge[0].high_ticks, 80);
  CHECK_EQ(s.fw.last_cmd_seq(), last);
  CHECK(s.fw.faults() & proto::Faults::BAD_COMMAND);
  CHECK_EQ(Session::count(s.replies(), proto::MSG_FAULT), 1);
  // a rejected command does not feed the watchdog
  s.advance(s.fw.config().watchdog_ms * 1000UL);
  CHECK(!s.fw.armed());
}

TEST(command_seq_wraps) {
  Session s;
  s.hello();
  s.seq = 65534;
  s.command(0, 0, 0);
  s.command(0, 0, proto::CommandFlags::ENABLE);  // 65535
  s.command(5000, 0, proto::CommandFlags::ENABLE);  // 0
  CHECK(s.fw.armed());
  CHECK_EQ(s.fw.last_cmd_seq(), 0);
  CHECK_EQ(board.bridge[0].high_ticks, 400);
}

TEST(watchdog_trips_at_the_timeout_and_rearm_needs_a_disable) {
  Session s;
  const uint32_t timeout_us = s.driving(proto::CommandFlags::ENABLE);
  s.advance(timeout_us - 1, 1);
  CHECK(s.fw.armed());
  CHECK_EQ(board.bridge[0].high_ticks, 320);
  s.advance(1, 1);
  CHECK(!s.fw.armed());
  CHECK(s.outputs_off());
  CHECK(s.fw.status() & proto::Status::WATCHDOG_TRIPPED);
  CHECK(s.fw.faults() & proto::Faults::WATCHDOG);
  std::vector<proto::Message> r = s.replies();
  const proto::Message* f = Session::find(r, proto::MSG_FAULT);
  CHECK(f && f->fault.code == proto::FaultCode::WATCHDOG && f->fault.detail == timeout_us);
  s.command(4000, 4000, proto::CommandFlags::ENABLE);  // still ENABLE: no rising edge
  CHECK(!s.fw.armed());
  CHECK(s.outputs_off());
  s.command(0, 0, 0);
  s.command(4000, 4000, proto::CommandFlags::ENABLE);
  CHECK(s.fw.armed());
  CHECK(!(s.fw.status() & proto::Status::WATCHDOG_TRIPPED));
  CHECK_EQ(s.fw.faults(), 0);  // re-arming clears the latched faults
}

TEST(watchdog_trip_keeps_the_brake_the_command_in_force_asked) {
  Session s;
  const uint32_t timeout_us = s.driving(proto::CommandFlags::ENABLE | proto::CommandFlags::BRAKE);
  CHECK(board.bridge[0].enable && board.bridge[1].enable);
  s.advance(timeout_us + 250, 250);  // polled every 250 us: the trip is seen up to 250 us late
  CHECK(!s.fw.armed());
  CHECK(s.fw.status() & proto::Status::WATCHDOG_TRIPPED);
  CHECK(s.fw.status() & proto::Status::BRAKE);
  CHECK(board.bridge[0].enable && board.bridge[1].enable);  // low-side brake, not coast
  CHECK_EQ(board.bridge[0].high_ticks + board.bridge[1].high_ticks, 0);
  std::vector<proto::Message> r = s.replies();
  const proto::Message* f = Session::find(r, proto::MSG_FAULT);
  // detail: the us since the last accepted Command, as seen by the check
  CHECK(f && f->fault.code == proto::FaultCode::WATCHDOG && f->fault.detail == timeout_us);
  s.command(0, 0, 0);  // a Command without BRAKE releases it: coast
  CHECK(s.outputs_off());
  CHECK(!(s.fw.status() & proto::Status::BRAKE));
}

TEST(watchdog_fault_detail_is_the_time_since_the_last_command) {
  Session s;
  const uint32_t timeout_us = s.driving(proto::CommandFlags::ENABLE);
  s.advance(timeout_us - 100, 100);
  board.now_us += 3000;  // the loop was held 3 ms past the deadline
  s.fw.poll(board.now_us);
  std::vector<proto::Message> r = s.replies();
  const proto::Message* f = Session::find(r, proto::MSG_FAULT);
  CHECK(f && f->fault.code == proto::FaultCode::WATCHDOG);
  CHECK_EQ(f->fault.detail, timeout_us + 2900);
  CHECK(s.outputs_off());  // no BRAKE in force: coast
}

TEST(brake_works_disarmed_estop_overrides_it) {
  Session s;
  s.hello();
  s.command(3000, 3000, proto::CommandFlags::BRAKE);  // the host's stop: ENABLE clear, BRAKE
  CHECK(!s.fw.armed());
  CHECK(board.bridge[0].enable && board.bridge[1].enable);
  CHECK_EQ(board.bridge[0].high_ticks + board.bridge[1].high_ticks, 0);
  CHECK(s.fw.status() & proto::Status::BRAKE);
  s.command(3000, 3000, proto::CommandFlags::BRAKE | proto::CommandFlags::ESTOP);
  CHECK(s.outputs_off());  // e-stop: bridges off whatever BRAKE says
  CHECK(!(s.fw.status() & proto::Status::BRAKE));
}

TEST(estop_command_latches_until_reset_then_an_enable_edge) {
  Session s;
  s.settle();  // the loop closed since boot for the reset settle time
  s.arm();
  s.command(6000, 0, proto::CommandFlags::ENABLE | proto::CommandFlags::ESTOP);
  CHECK(!s.fw.armed());
  CHECK(s.outputs_off());
  CHECK(s.fw.status() & proto::Status::ESTOP);
  CHECK(!s.rearm(6000));  // PROTOCOL.md 6: Commands without ESTOP never clear the latch
  CHECK(!s.rearm(6000));
  CHECK(s.fw.status() & proto::Status::ESTOP);
  CHECK(s.outputs_off());
  s.command(0, 0, proto::CommandFlags::RESET);
  CHECK(!(s.fw.status() & proto::Status::ESTOP));
  CHECK(!s.fw.armed());  // RESET never arms
  CHECK(s.outputs_off());
  s.command(6000, 0, proto::CommandFlags::ENABLE);  // the ENABLE edge after the RESET
  CHECK(s.fw.armed());
  CHECK_EQ(board.bridge[0].high_ticks, 480);
}

TEST(reset_with_estop_set_is_ignored) {
  Session s;
  s.arm();
  s.command(0, 0, proto::CommandFlags::ESTOP);
  s.command(0, 0, proto::CommandFlags::ESTOP | proto::CommandFlags::RESET);
  CHECK(s.fw.status() & proto::Status::ESTOP);
  CHECK(!s.rearm(6000));
}

TEST(reset_is_never_an_arming_edge) {
  Session s;
  s.settle();  // the loop closed since boot for the reset settle time
  s.arm();
  s.command(0, 0, proto::CommandFlags::ESTOP);
  s.command(0, 0, 0);
  s.command(6000, 0, proto::CommandFlags::RESET | proto::CommandFlags::ENABLE);  // cleared, not armed
  CHECK(!(s.fw.status() & proto::Status::ESTOP));
  CHECK(!s.fw.armed());
  CHECK(s.outputs_off());
  s.command(6000, 0, proto::CommandFlags::ENABLE);  // RESET | ENABLE counted as ENABLE held: no edge
  CHECK(!s.fw.armed());
  CHECK(s.rearm(6000));  // a Command without ENABLE, then ENABLE
  // RESET while armed and not latched changes nothing
  s.command(6000, 0, proto::CommandFlags::RESET | proto::CommandFlags::ENABLE);
  CHECK(s.fw.armed());
  CHECK_EQ(board.bridge[0].high_ticks, 480);
}

TEST(hello_does_not_clear_the_estop) {
  Session s;
  s.settle();  // the loop closed since boot for the reset settle time
  s.arm();
  s.command(0, 0, proto::CommandFlags::ESTOP);
  s.hello();  // a new session: faults cleared, the latch kept
  CHECK(s.fw.status() & proto::Status::ESTOP);
  CHECK(!s.rearm(6000));
  s.command(0, 0, proto::CommandFlags::RESET);
  CHECK(s.rearm(6000));
}

TEST(estop_input_latches_until_reset_with_the_loop_closed) {
  Session s;
  s.arm();
  s.command(6000, 0, proto::CommandFlags::ENABLE);
  board.estop_open = true;
  s.fw.poll(board.now_us);
  CHECK(!s.fw.armed());
  CHECK(s.outputs_off());  // at the first poll that sees the loop open
  CHECK(s.fw.faults() & proto::Faults::ESTOP_INPUT);
  CHECK(!s.rearm(6000));  // the loop is still open
  s.command(0, 0, proto::CommandFlags::RESET);  // ignored while the loop is open
  CHECK(s.fw.status() & proto::Status::ESTOP);
  CHECK(!s.rearm(6000));
  board.estop_open = false;
  // closed again: 5 s of arming attempts (ENABLE edges, watchdog fed) never drive without a RESET
  for (int i = 0; i < 500; ++i) {
    s.advance(10000, 500);
    CHECK(!s.rearm(6000));
    CHECK(s.outputs_off());
    if (s.fw.armed() || !s.outputs_off()) break;
  }
  CHECK(s.fw.status() & proto::Status::ESTOP);
  s.command(0, 0, proto::CommandFlags::RESET);
  CHECK(!(s.fw.status() & proto::Status::ESTOP));
  CHECK(s.rearm(6000));
  CHECK_EQ(board.bridge[0].high_ticks, 480);
}

TEST(reset_before_the_poll_sees_the_loop_open_is_ignored) {
  Session s;
  s.arm();
  s.command(0, 0, proto::CommandFlags::ESTOP);
  board.estop_open = true;  // opened, not yet polled
  s.command(0, 0, proto::CommandFlags::RESET);
  CHECK(s.fw.status() & proto::Status::ESTOP);
}

TEST(loop_open_at_boot_latches_the_estop) {
  shim::reset();
  board.estop_open = true;
  Firmware fw;
  fw.begin(board.now_us);
  CHECK(fw.status() & proto::Status::ESTOP);
  CHECK(fw.faults() & proto::Faults::ESTOP_INPUT);
  board.estop_open = false;
  fw.poll(board.now_us + 100);
  CHECK(fw.status() & proto::Status::ESTOP);  // closing it is not a reset
}

TEST(brake_enables_the_bridge_at_zero_duty) {
  Session s;
  s.arm();
  s.command(6000, 6000, proto::CommandFlags::ENABLE | proto::CommandFlags::BRAKE);
  CHECK(board.bridge[0].enable);
  CHECK_EQ(board.bridge[0].high_ticks, 0);
  CHECK(s.fw.status() & proto::Status::BRAKE);
}

TEST(config_applies_when_disarmed_busy_when_armed) {
  Session s;
  s.hello();
  proto::Config c = boot_config();
  c.watchdog_ms = 300;
  c.pwm_hz = 16000;
  c.feedback_period_us = 5000;
  s.replies();
  s.send(c);
  std::vector<proto::Message> r = s.replies();
  const proto::Message* a = Session::find(r, proto::MSG_CONFIG_ACK);
  CHECK(a && a->config_ack.result == proto::ConfigResult::OK && a->config_ack.watchdog_ms == 300);
  CHECK_EQ(board.period_ticks, 1000);
  CHECK(s.fw.status() & proto::Status::CONFIGURED);
  s.advance(100000);
  CHECK_EQ(Session::count(s.replies(), proto::MSG_FEEDBACK), 20);
  s.command(0, 0, 0);
  s.command(0, 0, proto::CommandFlags::ENABLE);
  c.watchdog_ms = 50;
  s.send(c);
  r = s.replies();
  a = Session::find(r, proto::MSG_CONFIG_ACK);
  CHECK(a && a->config_ack.result == proto::ConfigResult::BUSY && a->config_ack.watchdog_ms == 300);
  CHECK_EQ(s.fw.config().watchdog_ms, 300);
}

TEST(config_clamped_and_rejected_acks) {
  Session s;
  proto::Config c = boot_config();
  c.pwm_hz = 8000;
  s.replies();
  s.send(c);
  std::vector<proto::Message> r = s.replies();
  const proto::Message* a = Session::find(r, proto::MSG_CONFIG_ACK);
  CHECK(a && a->config_ack.result == proto::ConfigResult::CLAMPED && a->config_ack.pwm_hz == fw::kPwmHzMin);
  c = boot_config();
  c.drive_cpr = 0;
  s.send(c);
  r = s.replies();
  a = Session::find(r, proto::MSG_CONFIG_ACK);
  CHECK(a && a->config_ack.result == proto::ConfigResult::REJECTED && a->config_ack.drive_cpr == 2048);
  CHECK(s.fw.faults() & proto::Faults::CONFIG_REJECTED);
}

TEST(garbage_never_changes_an_output_and_loses_nothing) {
  Session s;
  s.arm();
  s.command(3000, -2000, proto::CommandFlags::ENABLE);
  const BridgeOutput before0 = board.bridge[0], before1 = board.bridge[1];
  srand(11);
  std::vector<uint8_t> junk;
  for (int i = 0; i < 20000; ++i) junk.push_back((uint8_t)rand());
  s.bytes(junk);
  CHECK_EQ(board.bridge[0].high_ticks, before0.high_ticks);
  CHECK_EQ(board.bridge[1].high_ticks, before1.high_ticks);
  CHECK_EQ(board.bridge[1].reverse, before1.reverse);
  CHECK(s.fw.armed());
  CHECK(s.fw.faults() & proto::Faults::RX_FRAME);
  CHECK(s.fw.rx_stats().framing_errors + s.fw.rx_stats().crc_errors > 50);  // ~78 delimiters in the junk
  s.bytes(std::vector<uint8_t>(1, 0));  // end whatever partial frame the junk left
  s.command(1000, 1000, proto::CommandFlags::ENABLE);  // the next valid command still lands
  CHECK_EQ(board.bridge[0].high_ticks, 80);
}

TEST(every_corrupted_or_truncated_command_is_rejected) {
  Session s;
  s.arm();
  s.command(3000, 3000, proto::CommandFlags::ENABLE);
  const unsigned writes = board.bridge_writes;
  proto::Command c;
  c.seq = s.seq++;
  c.drive_duty = -9000;
  c.steer_duty = 9000;
  c.flags = proto::CommandFlags::ENABLE;
  const std::vector<uint8_t> good = s.frame(c);
  for (size_t i = 0; i + 1 < good.size(); ++i) {      // not the delimiter
    for (int bit = 0; bit < 8; ++bit) {
      std::vector<uint8_t> bad = good;
      bad[i] ^= (uint8_t)(1u << bit);
      s.bytes(std::vector<uint8_t>(1, 0));
      s.bytes(bad);
      s.bytes(std::vector<uint8_t>(1, 0));
    }
  }
  for (size_t n = 1; n + 1 < good.size(); ++n) {        // truncated: a prefix, then a delimiter
    std::vector<uint8_t> cut(good.begin(), good.begin() + n);
    cut.push_back(0);
    s.bytes(cut);
  }
  CHECK_EQ(board.bridge_writes, writes);
  CHECK_EQ(board.bridge[0].high_ticks, 240);
  CHECK(!board.bridge[0].reverse);
  s.bytes(good);  // the intact frame is accepted
  CHECK_EQ(board.bridge[0].high_ticks, 720);
  CHECK(board.bridge[0].reverse);
}

TEST(out_of_range_duty_rejected) {
  Session s;
  s.arm();
  s.command(3000, 0, proto::CommandFlags::ENABLE);
  // proto::encode refuses an out-of-range field: frame the raw bytes directly
  proto::Command c;
  c.seq = s.seq++;
  c.drive_duty = 10001;
  c.steer_duty = 0;
  c.flags = proto::CommandFlags::ENABLE;
  s.bytes(raw_frame(proto::PROTOCOL_VERSION, c));
  CHECK_EQ(s.fw.rx_stats().bad_value, 1);
  CHECK_EQ(board.bridge[0].high_ticks, 240);
}

TEST(telemetry_relayed_verbatim_or_dropped_without_blocking) {
  Session s;
  proto::TelemetryState t;
  memset(&t, 0, sizeof t);
  t.seq = 77;
  t.sample = 5;
  t.x = 1.5f;
  const std::vector<uint8_t> wire = s.frame(t);
  s.bytes(wire);
  CHECK(board.relay == wire);
  proto::Config c = boot_config();
  c.telemetry_relay = 0;
  s.send(c);
  s.bytes(wire);
  CHECK_EQ(board.relay.size(), wire.size());  // relay off
  c.telemetry_relay = 1;
  s.send(c);
  board.relay_room = 10;  // Serial1 busy
  s.bytes(wire);
  CHECK_EQ(s.fw.relay_dropped(), 1);
  CHECK(s.fw.faults() & proto::Faults::RELAY_OVERFLOW);
}

TEST(full_tx_buffer_drops_frames_and_carries_on) {
  Session s;
  s.arm();
  board.tx_room = 0;
  s.advance(100000);
  CHECK(s.fw.tx_dropped() >= 10);
  CHECK(s.fw.armed() == false);  // the watchdog still runs: no command for 100 ms
  board.tx_room = 1u << 20;
  s.replies();
  s.advance(20000);
  CHECK(Session::count(s.replies(), proto::MSG_FEEDBACK) >= 1);
}

TEST(undervoltage_disarms_and_blocks_arming_absent_sense_does_not) {
  Session s;
  s.arm();
  board.battery_mv = 9000;
  s.advance(5000);  // the filter follows within a few samples
  CHECK(!s.fw.armed());
  CHECK(s.fw.faults() & proto::Faults::UNDERVOLTAGE);
  CHECK(!s.rearm(1000));
  board.battery_mv = 0;  // not wired
  s.advance(1000);
  CHECK(s.rearm(1000));
}

TEST(undervoltage_coasts_even_under_brake) {
  Session s;
  s.arm();
  s.command(0, 0, proto::CommandFlags::ENABLE | proto::CommandFlags::BRAKE);
  CHECK(board.bridge[0].enable && board.bridge[1].enable);  // braking
  board.battery_mv = 9000;
  for (int i = 0; i < 200 && !(s.fw.faults() & proto::Faults::UNDERVOLTAGE); ++i) s.advance(100, 100);
  CHECK(s.fw.faults() & proto::Faults::UNDERVOLTAGE);
  CHECK(s.outputs_off());  // at the poll that saw it, not at the next Command
  CHECK(!(s.fw.status() & proto::Status::BRAKE));
  CHECK(!s.fw.armed());
  board.battery_mv = 12000;
  s.advance(5000);
  CHECK(board.bridge[0].enable && board.bridge[1].enable);  // recovered: the BRAKE in force holds again
  CHECK_EQ(board.bridge[0].high_ticks + board.bridge[1].high_ticks, 0);
  CHECK(s.fw.status() & proto::Status::BRAKE);
}

TEST(low_battery_status) {
  Session s;
  board.battery_mv = 10500;
  s.advance(20000);
  CHECK(s.fw.status() & proto::Status::LOW_BATTERY);
  CHECK(!(s.fw.faults() & proto::Faults::UNDERVOLTAGE));
}

TEST(encoder_errors_latch_their_fault) {
  Session s;
  s.arm();
  board.enc_errors[1] = 3;
  s.advance(20000);
  CHECK(s.fw.faults() & proto::Faults::STEER_ENCODER);
  CHECK(!(s.fw.faults() & proto::Faults::DRIVE_ENCODER));
}

TEST(incompatible_hello_refused) {
  Session s;
  proto::Hello h;
  memset(&h, 0, sizeof h);
  h.protocol_version = (uint8_t)(proto::PROTOCOL_VERSION + 1);
  h.seq = s.seq++;
  s.bytes(raw_frame(h.protocol_version, h));  // a Hello of another version still decodes (frozen layout)
  CHECK(s.fw.faults() & proto::Faults::VERSION);
  CHECK(!(s.fw.status() & proto::Status::HOST_SEEN));
  CHECK(!s.rearm(1000));
  // PROTOCOL.md 5: Commands are ignored: not echoed, no brake, the watchdog not fed
  const uint16_t echoed = s.fw.last_cmd_seq();
  s.command(0, 0, proto::CommandFlags::BRAKE);
  CHECK_EQ(s.fw.last_cmd_seq(), echoed);
  CHECK(s.outputs_off());
}

TEST(ping_answered_with_pong) {
  Session s;
  board.now_us = 4242;
  proto::Ping p;
  p.host_time_us = 0xDEADBEEF;
  s.replies();
  s.send(p);
  std::vector<proto::Message> r = s.replies();
  const proto::Message* m = Session::find(r, proto::MSG_PONG);
  CHECK(m && m->pong.host_time_us == 0xDEADBEEF && m->pong.mcu_time_us == 4242);
}

TEST(rx_overrun_latches_its_fault_once) {
  Session s;
  s.arm();
  s.replies();
  board.rx_overruns += 3;
  s.advance(1000);
  board.rx_overruns += 2;
  s.advance(1000);
  CHECK(s.fw.faults() & proto::Faults::RX_OVERRUN);
  CHECK_EQ(Session::count(s.replies(), proto::MSG_FAULT), 1);
  CHECK(s.fw.armed());  // lost bytes alone do not stop the motors; the watchdog does
}

// ------------------------------------------------------------------ e-stop reset (PROTOCOL.md 6)

namespace {

const uint32_t kSettleUs = (uint32_t)fw::kResetClosedMs * 1000UL;
const uint32_t kDebounceUs = (uint32_t)fw::kResetButtonDebounceMs * 1000UL;

// The Log lines of these messages with this code: their args
std::vector<int32_t> logs(const std::vector<proto::Message>& ms, uint16_t code) {
  std::vector<int32_t> out;
  for (const proto::Message& m : ms)
    if (m.type == proto::MSG_LOG && m.log.code == code) out.push_back(m.log.arg);
  return out;
}

// Opens the e-stop loop (seen by a poll), closes it (seen by the next poll): latched, the settle
// time running from now
void open_and_close(Session& s) {
  board.estop_open = true;
  s.advance(500, 500);
  board.estop_open = false;
  s.advance(500, 500);
}

// A Command without RESET, then one with it (a rising edge), ENABLE clear
void reset_edge(Session& s, uint8_t more = 0) {
  s.command(0, 0, 0);
  s.command(0, 0, (uint8_t)(proto::CommandFlags::RESET | more));
}

}  // namespace

TEST(reset_is_honoured_only_on_a_rising_edge) {
  Session s;
  s.settle();
  s.arm();
  s.command(0, 0, proto::CommandFlags::ESTOP);
  s.replies();
  s.command(0, 0, proto::CommandFlags::RESET);  // an edge: the previous Command had RESET clear
  CHECK(!s.fw.estop_latched());
  std::vector<proto::Message> r = s.replies();
  CHECK(logs(r, proto::LogCode::RESET) == std::vector<int32_t>{proto::ResetSource::HOST});
  // RESET held: the loop opens, the held RESET is refused once (the edge was consumed: no log),
  // the loop closes and settles: still nothing, whatever the held RESET
  s.command(0, 0, proto::CommandFlags::ESTOP | proto::CommandFlags::RESET);  // still held (no edge)
  CHECK(s.fw.estop_latched());
  r = s.replies();
  CHECK(logs(r, proto::LogCode::RESET_REFUSED).empty());
  s.command(0, 0, proto::CommandFlags::RESET);
  board.estop_open = true;
  s.advance(500, 500);
  for (int i = 0; i < 5; ++i) s.command(0, 0, proto::CommandFlags::RESET);
  board.estop_open = false;
  s.advance(2 * kSettleUs, 500);
  for (int i = 0; i < 5; ++i) s.command(0, 0, proto::CommandFlags::RESET);  // held across the closing
  CHECK(s.fw.estop_latched());
  r = s.replies();
  CHECK(logs(r, proto::LogCode::RESET).empty() && logs(r, proto::LogCode::RESET_REFUSED).empty());
  CHECK(s.fw.status() & proto::Status::RESET_READY);
  reset_edge(s);  // released, then pressed again: a new edge
  CHECK(!s.fw.estop_latched());
  CHECK(logs(s.replies(), proto::LogCode::RESET) == std::vector<int32_t>{proto::ResetSource::HOST});
}

TEST(reset_edge_refused_until_the_loop_was_closed_100_ms) {
  const uint32_t refused_ms[] = {0, 5, 10, 20, 50, 99};
  for (uint32_t ms : refused_ms) {
    Session s;
    s.settle();
    open_and_close(s);
    s.advance(ms * 1000UL, 500);
    s.replies();
    reset_edge(s);
    CHECK(s.fw.estop_latched());
    std::vector<proto::Message> r = s.replies();
    CHECK(logs(r, proto::LogCode::RESET_REFUSED) == std::vector<int32_t>{proto::ResetRefusal::NOT_SETTLED});
    CHECK(logs(r, proto::LogCode::RESET).empty());
    CHECK(!(s.fw.status() & proto::Status::RESET_READY));
    if (!s.fw.estop_latched()) printf("  cleared %u ms after closing\n", (unsigned)ms);
  }
  const uint32_t honoured_ms[] = {100, 101, 250, 5000};
  for (uint32_t ms : honoured_ms) {
    Session s;
    s.settle();
    open_and_close(s);
    s.advance(ms * 1000UL, 500);
    CHECK(s.fw.status() & proto::Status::RESET_READY);
    s.replies();
    reset_edge(s);
    CHECK(!s.fw.estop_latched());
    CHECK(logs(s.replies(), proto::LogCode::RESET) == std::vector<int32_t>{proto::ResetSource::HOST});
    if (s.fw.estop_latched()) printf("  refused %u ms after closing\n", (unsigned)ms);
  }
}

TEST(reset_edge_with_estop_or_the_loop_open_refused) {
  Session s;
  s.settle();
  s.command(0, 0, proto::CommandFlags::ESTOP);
  s.replies();
  reset_edge(s, proto::CommandFlags::ESTOP);
  CHECK(s.fw.estop_latched());
  CHECK(logs(s.replies(), proto::LogCode::RESET_REFUSED) == std::vector<int32_t>{proto::ResetRefusal::WITH_ESTOP});
  board.estop_open = true;
  s.advance(500, 500);
  reset_edge(s);
  CHECK(s.fw.estop_latched());
  CHECK(logs(s.replies(), proto::LogCode::RESET_REFUSED) == std::vector<int32_t>{proto::ResetRefusal::INPUT_OPEN});
  board.estop_open = false;  // closed, not yet polled: counts from the poll that sees it
  reset_edge(s);
  CHECK(s.fw.estop_latched());
  CHECK(logs(s.replies(), proto::LogCode::RESET_REFUSED) == std::vector<int32_t>{proto::ResetRefusal::INPUT_OPEN});
  s.advance(kSettleUs + 500, 500);
  reset_edge(s);
  CHECK(!s.fw.estop_latched());
  // not latched: a RESET edge does nothing and says nothing
  s.replies();
  reset_edge(s);
  std::vector<proto::Message> r = s.replies();
  CHECK(logs(r, proto::LogCode::RESET).empty() && logs(r, proto::LogCode::RESET_REFUSED).empty());
}

TEST(reset_edge_within_100_ms_of_boot_refused) {
  Session s;  // the loop closed at boot: it counts as closed from boot on
  s.command(0, 0, proto::CommandFlags::ESTOP);
  s.advance(90000, 500);
  s.replies();
  reset_edge(s);
  CHECK(s.fw.estop_latched());
  CHECK(logs(s.replies(), proto::LogCode::RESET_REFUSED) == std::vector<int32_t>{proto::ResetRefusal::NOT_SETTLED});
  s.advance(10000, 500);
  reset_edge(s);
  CHECK(!s.fw.estop_latched());
}

TEST(reset_button_debounced_and_under_the_settle_rule) {
  Session s;
  s.settle();
  s.command(0, 0, proto::CommandFlags::ESTOP);
  s.replies();
  board.reset_button = true;  // pressed for less than the debounce time: nothing
  s.advance(kDebounceUs - 1000, 500);
  board.reset_button = false;
  s.advance(kDebounceUs * 2, 500);
  for (int i = 0; i < 5; ++i) {  // a bouncing contact: never stable long enough
    board.reset_button = !board.reset_button;
    s.advance(kDebounceUs / 2, 500);
  }
  board.reset_button = false;
  s.advance(kDebounceUs * 2, 500);
  CHECK(s.fw.estop_latched());
  std::vector<proto::Message> r = s.replies();
  CHECK(logs(r, proto::LogCode::RESET).empty() && logs(r, proto::LogCode::RESET_REFUSED).empty());
  board.reset_button = true;  // a press: low and stable for the debounce time from the poll seeing it
  s.advance(kDebounceUs, 500);
  CHECK(s.fw.estop_latched());
  s.advance(500, 500);
  CHECK(!s.fw.estop_latched());
  CHECK(logs(s.replies(), proto::LogCode::RESET) == std::vector<int32_t>{proto::ResetSource::BUTTON});
  CHECK(!s.fw.armed());  // a reset never arms
  // held: one press, one request; the loop opens and closes under the held button: nothing
  open_and_close(s);
  s.advance(2 * kSettleUs, 500);
  CHECK(s.fw.estop_latched());
  board.reset_button = false;
  s.advance(kDebounceUs, 500);
  s.replies();
  // a press 50 ms after the loop closed: refused; the loop open: refused
  open_and_close(s);
  s.advance(50000 - kDebounceUs, 500);
  board.reset_button = true;
  s.advance(kDebounceUs + 500, 500);
  CHECK(s.fw.estop_latched());
  CHECK(logs(s.replies(), proto::LogCode::RESET_REFUSED) == std::vector<int32_t>{proto::ResetRefusal::NOT_SETTLED});
  board.reset_button = false;
  board.estop_open = true;
  s.advance(kDebounceUs + 500, 500);
  board.reset_button = true;
  s.advance(kDebounceUs + 500, 500);
  CHECK(logs(s.replies(), proto::LogCode::RESET_REFUSED) == std::vector<int32_t>{proto::ResetRefusal::INPUT_OPEN});
  board.reset_button = false;
  board.estop_open = false;
  s.advance(kSettleUs + kDebounceUs, 500);
  board.reset_button = true;
  s.advance(kDebounceUs + 500, 500);
  CHECK(!s.fw.estop_latched());
}

TEST(estop_latch_persists_in_eeprom_across_an_mcu_reset) {
  Session s;
  CHECK_EQ(board.eeprom[fw::kEstopLatchEepromAddr], 0xFF);  // freshly flashed: erased, not latched
  CHECK(!s.fw.estop_latched());
  s.settle();
  s.arm();
  s.command(0, 0, proto::CommandFlags::ESTOP);
  s.command(0, 0, proto::CommandFlags::ESTOP);
  CHECK_EQ(board.eeprom[fw::kEstopLatchEepromAddr], fw::kEstopLatchMagic);
  CHECK_EQ(board.eeprom_writes, 1);  // written only when the latch changes
  for (int i = 0; i < 3; ++i) {  // a watchdog reset, a DTR reset, a power cycle: still latched
    shim::power_cycle();
    Firmware fw;
    fw.begin(board.now_us);
    CHECK(fw.estop_latched());
    CHECK(fw.status() & proto::Status::ESTOP);
  }
  shim::power_cycle();
  board.eeprom[fw::kEstopLatchEepromAddr] = fw::kEstopLatchMagic;
  Firmware fw;
  fw.begin(board.now_us);
  CHECK(fw.estop_latched());
  for (uint32_t step = 500; step <= kSettleUs; step += 500) fw.poll(board.now_us + step);
  board.now_us += kSettleUs;
  const unsigned writes = board.eeprom_writes;
  // the reset clears the byte (one write); after a restart the board is not latched
  proto::Command c;
  c.seq = 1;
  c.drive_duty = c.steer_duty = 0;
  c.flags = proto::CommandFlags::RESET;
  uint8_t buf[proto::MAX_FRAME_BYTES];
  const size_t n = proto::encode(c, buf, sizeof buf);
  for (size_t i = 0; i < n; ++i) fw.on_byte(buf[i], board.now_us);
  CHECK(!fw.estop_latched());
  CHECK_EQ(board.eeprom_writes, writes + 1);
  CHECK(board.eeprom[fw::kEstopLatchEepromAddr] != fw::kEstopLatchMagic);
  shim::power_cycle();
  Firmware again;
  again.begin(board.now_us);
  CHECK(!again.estop_latched());
  const uint8_t others[] = {0x00, 0x5A, 0xA4, 0xFF};  // anything but the magic value reads as clear
  for (uint8_t v : others) {
    shim::power_cycle();
    board.eeprom[fw::kEstopLatchEepromAddr] = v;
    Firmware other;
    other.begin(board.now_us);
    CHECK(!other.estop_latched());
  }
}

TEST(status_estop_input_and_reset_ready) {
  Session s;
  s.settle();
  CHECK(!(s.fw.status() & (proto::Status::ESTOP_INPUT | proto::Status::RESET_READY)));
  board.estop_open = true;
  s.advance(500, 500);
  CHECK(s.fw.status() & proto::Status::ESTOP_INPUT);
  CHECK(!(s.fw.status() & proto::Status::RESET_READY));
  board.estop_open = false;
  s.advance(500, 500);
  CHECK(!(s.fw.status() & proto::Status::ESTOP_INPUT));  // not latched: the input as it is now
  CHECK(s.fw.status() & proto::Status::ESTOP);
  s.advance(kSettleUs - 1000, 500);
  CHECK(!(s.fw.status() & proto::Status::RESET_READY));
  s.advance(1000, 500);
  CHECK(s.fw.status() & proto::Status::RESET_READY);
  s.replies();
  s.advance(10000, 500);  // in the Feedback too
  const std::vector<proto::Message> r = s.replies();
  const proto::Message* f = Session::find(r, proto::MSG_FEEDBACK);
  CHECK(f && (f->feedback.status & proto::Status::RESET_READY) && !(f->feedback.status & proto::Status::ESTOP_INPUT));
  reset_edge(s);
  CHECK(!(s.fw.status() & (proto::Status::ESTOP | proto::Status::RESET_READY)));
  s.command(0, 0, proto::CommandFlags::ESTOP);  // latched with the loop long closed: ready at once
  CHECK(s.fw.status() & proto::Status::RESET_READY);
}

TEST(feedback_carries_the_rx_counters) {
  Session s;
  s.hello();
  const std::vector<uint8_t> good = s.frame(proto::Ping());
  for (int i = 0; i < 3; ++i) {  // three rejected frames: one CRC error, two too short
    std::vector<uint8_t> bad = good;
    bad[2] ^= 0x10;
    s.bytes(bad);
  }
  s.bytes(std::vector<uint8_t>{0x05, 0x01, 0x00, 0x07, 0x00});
  board.rx_overruns = 0xFFFE;
  s.replies();
  s.advance(10000);
  std::vector<proto::Message> r = s.replies();
  const proto::Message* f = Session::find(r, proto::MSG_FEEDBACK);
  CHECK(f != nullptr);
  if (!f) return;
  const proto::Stats& st = s.fw.rx_stats();
  CHECK_EQ(f->feedback.rx_errors, st.crc_errors + st.framing_errors + st.unknown_type + st.bad_length +
                                      st.version_mismatch + st.bad_value);
  CHECK_EQ(f->feedback.rx_errors, 5);
  CHECK_EQ(f->feedback.rx_overruns, 0xFFFE);
  board.rx_overruns = (uint16_t)(board.rx_overruns + 3);  // wraps at 2^16
  s.advance(10000);
  r = s.replies();
  f = Session::find(r, proto::MSG_FEEDBACK);
  CHECK(f && f->feedback.rx_overruns == 1);
}

TEST(hello_announces_the_reset_button) {
  Session s;
  const std::vector<proto::Message> r = s.replies();
  const proto::Message* h = Session::find(r, proto::MSG_HELLO);
  CHECK(h && (h->hello.capabilities & proto::Capabilities::RESET_BUTTON));
  CHECK(h && (h->hello.capabilities & proto::Capabilities::ESTOP_INPUT));
}

// ------------------------------------------------------------------ IMU

namespace {
const proto::Message* last_feedback(const std::vector<proto::Message>& r) {
  const proto::Message* f = nullptr;
  for (const proto::Message& m : r)
    if (m.type == proto::MSG_FEEDBACK) f = &m;
  return f;
}
}  // namespace

TEST(imu_configured_at_boot_and_in_the_hello) {
  Session s(CLMR_IMU_WHO_MPU6050);
  const std::vector<proto::Message> r = s.replies();
  const proto::Message* h = Session::find(r, proto::MSG_HELLO);
  CHECK(h && (h->hello.capabilities & proto::Capabilities::IMU));
  CHECK(s.fw.imu().present());
  CHECK_EQ(board.imu_regs[CLMR_IMU_PWR_MGMT_1], CLMR_IMU_PWR_CLKSEL_PLL_GYRO_X);  // awake
  CHECK_EQ(board.imu_regs[CLMR_IMU_GYRO_CONFIG], 1 << 3);   // FS_SEL 1: +-500 deg/s
  CHECK_EQ(board.imu_regs[CLMR_IMU_ACCEL_CONFIG], 1 << 3);  // AFS_SEL 1: +-4 g
  CHECK_EQ(board.imu_regs[CLMR_IMU_CONFIG], CLMR_IMU_DLPF_42HZ);
  CHECK_EQ(proto::IMU_GYRO_FULL_SCALE_DPS, 500);
  CHECK_EQ(proto::IMU_ACCEL_FULL_SCALE_G, 4);
  Session icm(CLMR_IMU_WHO_ICM20600);
  CHECK(icm.fw.imu().present());
}

TEST(imu_absent_no_capability_no_fault_samples_zero) {
  Session s;
  const std::vector<proto::Message> r = s.replies();
  const proto::Message* h = Session::find(r, proto::MSG_HELLO);
  CHECK(h && !(h->hello.capabilities & proto::Capabilities::IMU));
  s.advance(50000);
  const std::vector<proto::Message> r2 = s.replies();
  const proto::Message* f = last_feedback(r2);
  CHECK(f != nullptr);
  if (!f) return;
  CHECK_EQ(f->feedback.imu_samples, 0);
  CHECK_EQ(f->feedback.gyro_z, 0);
  CHECK_EQ(f->feedback.faults & proto::Faults::IMU, 0);
  CHECK_EQ(Session::count(r2, proto::MSG_FAULT), 0);
}

TEST(imu_feedback_carries_the_mean_of_the_samples_since_the_last) {
  Session s(CLMR_IMU_WHO_MPU6050);
  shim::imu_set(-1310, 412, -8190);
  s.advance(100000, 100);  // 100 ms: 10 Feedbacks at the default 10 ms, 500 Hz sampling
  s.replies();
  const unsigned reads = board.imu_reads;
  s.advance(10000, 100);  // one feedback period
  const std::vector<proto::Message> r = s.replies();
  const proto::Message* f = last_feedback(r);
  CHECK(f != nullptr);
  if (!f) return;
  CHECK_EQ(f->feedback.imu_samples, 5);  // 10 ms at 2 ms
  CHECK_EQ(board.imu_reads - reads, 5u);
  CHECK_EQ(f->feedback.gyro_z, -1310);
  CHECK_EQ(f->feedback.accel_x, 412);
  CHECK_EQ(f->feedback.accel_y, -8190);
  // a value that changes within the period: the mean, rounded to nearest
  s.advance(4000, 100);  // two samples at 100
  shim::imu_set(101, 0, 0);
  s.advance(6000, 100);  // three at 101
  const std::vector<proto::Message> rr1 = s.replies();
  const proto::Message* g = last_feedback(rr1);
  CHECK(g != nullptr);
  // a burst is read when it starts (at 110, 112, 114 ms: -1310) and summed at the next poll: the
  // period's five samples are 3 x -1310 and 2 x 101, mean -745.6, rounded to nearest
  if (g) CHECK_EQ(g->feedback.gyro_z, -746);
}

TEST(imu_lost_is_a_latched_fault_that_never_disarms_and_recovers) {
  Session s(CLMR_IMU_WHO_MPU6050);
  shim::imu_set(5, 6, 7);
  s.arm();
  s.command(3000, 0, proto::CommandFlags::ENABLE);
  s.advance(20000, 100);
  s.replies();
  board.imu_fitted = false;  // the part stops answering
  s.command(3000, 0, proto::CommandFlags::ENABLE);
  s.advance(5000, 100);
  std::vector<proto::Message> r = s.replies();
  const proto::Message* fault = Session::find(r, proto::MSG_FAULT);
  CHECK(fault && fault->fault.code == proto::FaultCode::IMU && fault->fault.detail == proto::ImuFault::NO_ACK);
  CHECK(s.fw.armed());
  CHECK(board.bridge[0].enable && board.bridge[0].high_ticks > 0);  // still driving
  CHECK(s.fw.faults() & proto::Faults::IMU);
  s.command(3000, 0, proto::CommandFlags::ENABLE);
  s.advance(20000, 100);  // (the Feedback at 30 ms still holds the burst read at 20 ms)
  const std::vector<proto::Message> rr2 = s.replies();
  const proto::Message* f = last_feedback(rr2);
  CHECK(f != nullptr);
  if (f) {
    CHECK_EQ(f->feedback.imu_samples, 0);
    CHECK(f->feedback.faults & proto::Faults::IMU);
  }
  // back after the retry period: configured again (it may have lost power) and sampling
  board.imu_fitted = true;
  board.imu_regs[CLMR_IMU_PWR_MGMT_1] = CLMR_IMU_PWR_SLEEP;
  for (int i = 0; i < 12; ++i) {
    s.command(3000, 0, proto::CommandFlags::ENABLE);
    s.advance(10000, 100);
  }
  const std::vector<proto::Message> rr3 = s.replies();
  f = last_feedback(rr3);
  CHECK(f && f->feedback.imu_samples == 5 && f->feedback.gyro_z == 5);
  CHECK_EQ(board.imu_regs[CLMR_IMU_PWR_MGMT_1], CLMR_IMU_PWR_CLKSEL_PLL_GYRO_X);
  CHECK(s.fw.armed());
}

TEST(imu_hung_bus_times_out_as_no_ack) {
  Session s(CLMR_IMU_WHO_MPU6050);
  s.advance(10000, 100);
  s.replies();
  board.imu_hang = true;
  s.advance(10000, 100);
  const std::vector<proto::Message> rr4 = s.replies();
  const proto::Message* fault = Session::find(rr4, proto::MSG_FAULT);
  CHECK(fault && fault->fault.code == proto::FaultCode::IMU && fault->fault.detail == proto::ImuFault::NO_ACK);
  board.imu_hang = false;
  board.i2c_state = 0;  // hal::kI2cIdle: the bus released
  s.advance(120000, 100);
  CHECK(s.fw.imu().present());
}

TEST(imu_stuck_and_saturated) {
  Session s(CLMR_IMU_WHO_MPU6050);
  shim::imu_set(100, 0, 0);
  s.advance(20000, 100);
  CHECK_EQ(s.fw.faults() & proto::Faults::IMU, 0);
  s.replies();
  shim::imu_set(32767, 0, 0);  // gyro z at full scale
  s.advance(5000, 100);
  const std::vector<proto::Message> rr5 = s.replies();
  const proto::Message* fault = Session::find(rr5, proto::MSG_FAULT);
  CHECK(fault && fault->fault.detail == proto::ImuFault::SATURATED);
  s.hello();  // clears the latch
  shim::imu_set(10, 0, 0);
  s.advance(10000, 100);
  CHECK_EQ(s.fw.faults() & proto::Faults::IMU, 0);
  s.replies();
  board.imu_regs[CLMR_IMU_PWR_MGMT_1] = CLMR_IMU_PWR_SLEEP;  // asleep (a brown-out of the part): zeros
  s.advance(190000, 100);  // 95 identical bursts: not yet
  CHECK_EQ(s.fw.faults() & proto::Faults::IMU, 0);
  s.advance(20000, 100);
  const std::vector<proto::Message> r = s.replies();
  fault = Session::find(r, proto::MSG_FAULT);
  CHECK(fault && fault->fault.code == proto::FaultCode::IMU && fault->fault.detail == proto::ImuFault::STUCK);
  s.advance(10000, 100);
  const std::vector<proto::Message> r2 = s.replies();
  const proto::Message* f = last_feedback(r2);
  CHECK(f && f->feedback.imu_samples == 0);  // dead data are not averaged
}

TEST(imu_unknown_part_is_a_fault_and_not_fitted) {
  Session s(0x42);
  const std::vector<proto::Message> r = s.replies();
  const proto::Message* fault = Session::find(r, proto::MSG_FAULT);
  CHECK(fault && fault->fault.code == proto::FaultCode::IMU && fault->fault.detail == proto::ImuFault::WHO_AM_I);
  const proto::Message* h = Session::find(r, proto::MSG_HELLO);
  CHECK(h && !(h->hello.capabilities & proto::Capabilities::IMU));
  CHECK(!s.fw.imu().present());
}
