// Pure units: quadrature state machine, duty mapping, command watchdog, Config clamping.
#include <stdlib.h>

#include "check.h"
#include "cmd_watchdog.h"
#include "duty.h"
#include "fw_config.h"
#include "quadrature.h"
#include "settings.h"

namespace {
// Gray sequence of (A, B) for forward motion, as an encoder (or the harness) produces it
const uint8_t kA[4] = {0, 1, 1, 0}, kB[4] = {0, 0, 1, 1};

struct Encoder {
  int phase = 0;
  uint8_t state() const { return quad_state(kA[phase], kB[phase]); }
  void step(int dir) { phase = (phase + dir + 4) % 4; }
};
}  // namespace

// Decoder + running total, folded after every edge (fold_every = 1) or every n edges
struct Counter {
  volatile QuadDecoder d;
  QuadCount total = {0, 0};
  explicit Counter(uint8_t state) { quad_reset(d, state); }
  void edge(uint8_t state) { quad_update(d, state); }
  int32_t count() { quad_fold(d, total); return total.count; }
  uint16_t errors() { quad_fold(d, total); return total.errors; }
};

TEST(quadrature_counts_each_edge_both_directions) {
  Encoder e;
  Counter c(e.state());
  for (int i = 0; i < 1000; ++i) { e.step(+1); c.edge(e.state()); }
  CHECK_EQ(c.count(), 1000);
  for (int i = 0; i < 1500; ++i) { e.step(-1); c.edge(e.state()); }
  CHECK_EQ(c.count(), -500);
  CHECK_EQ(c.errors(), 0);
}

TEST(quadrature_forward_means_a_leads_b) {
  Counter c(quad_state(0, 0));
  c.edge(quad_state(1, 0));  // A rises first
  CHECK_EQ(c.count(), 1);
  c.edge(quad_state(1, 1));
  CHECK_EQ(c.count(), 2);
  c.edge(quad_state(1, 0));  // back: B falls
  CHECK_EQ(c.count(), 1);
}

TEST(quadrature_same_state_counts_nothing) {
  Counter c(quad_state(1, 1));
  for (int i = 0; i < 10; ++i) c.edge(quad_state(1, 1));  // bounce, or the other pin's handler
  CHECK_EQ(c.count(), 0);
  CHECK_EQ(c.errors(), 0);
}

TEST(quadrature_lost_edge_is_an_error_not_a_count) {
  for (int s = 0; s < 4; ++s) {
    Counter c((uint8_t)s);
    c.edge((uint8_t)(s ^ 3));  // both channels changed: an edge was missed
    CHECK_EQ(c.count(), 0);
    CHECK_EQ(c.errors(), 1);
  }
}

TEST(quadrature_random_walk_matches_the_model_across_folds) {
  srand(7);
  Encoder e;
  Counter c(e.state());
  long expected = 0;
  for (int i = 0; i < 200000; ++i) {
    const int dir = (rand() % 4) ? 1 : -1;  // drifts forward: beyond the 16-bit delta between folds
    e.step(dir);
    expected += dir;
    c.edge(e.state());
    if (i % 20000 == 0) quad_fold(c.d, c.total);
  }
  CHECK(expected > 70000);
  CHECK_EQ(c.count(), expected);
  CHECK_EQ(c.errors(), 0);
}

TEST(duty_ticks_round_to_nearest) {
  const PwmTiming period = pwm_timing(16000000UL, 20000);
  CHECK_EQ(period.period_ticks, 800);  // TOP = 799
  CHECK_EQ(duty_to_ticks(0, period), 0);
  CHECK_EQ(duty_to_ticks(10000, period), 800);
  CHECK_EQ(duty_to_ticks(-10000, period), 800);
  CHECK_EQ(duty_to_ticks(5000, period), 400);
  CHECK_EQ(duty_to_ticks(1, period), 0);     // 0.08 tick
  CHECK_EQ(duty_to_ticks(7, period), 1);     // 0.56 tick
  CHECK_EQ(duty_to_ticks(-3333, period), 267);
  CHECK_EQ(duty_to_ticks(-32768, period), 800);  // never beyond the period
  CHECK_EQ(duty_to_ticks(32767, period), 800);
}

TEST(duty_every_value_is_within_half_a_tick) {
  const uint32_t hz[4] = {16000, 20000, 30000, 40000};
  for (uint32_t f : hz) {
    const PwmTiming t = pwm_timing(16000000UL, f);
    for (int d = -10000; d <= 10000; ++d) {
      const double exact = (d < 0 ? -d : d) * (double)t.period_ticks / 10000.0;
      const double err = duty_to_ticks((int16_t)d, t) - exact;
      CHECK(err <= 0.505 && err >= -0.505);
    }
    CHECK_EQ(duty_to_ticks(10000, t), t.period_ticks);
  }
}

TEST(pwm_period_of_the_frequency_limits) {
  CHECK_EQ(pwm_timing(16000000UL, fw::kPwmHzMin).period_ticks, 1000);
  CHECK_EQ(pwm_timing(16000000UL, fw::kPwmHzMax).period_ticks, 400);
  CHECK_EQ(pwm_timing(16000000UL, 30000).period_ticks, 533);  // 30.02 kHz
}

TEST(bridge_output_coast_brake_and_direction) {
  const PwmTiming t800 = pwm_timing(16000000UL, 20000);
  BridgeOutput o = bridge_output(5000, t800, false, false);
  CHECK(!o.enable);
  CHECK_EQ(o.high_ticks, 0);
  o = bridge_output(5000, t800, true, true);
  CHECK(o.enable);
  CHECK_EQ(o.high_ticks, 0);
  o = bridge_output(5000, t800, false, true);  // braking needs no arming
  CHECK(o.enable);
  CHECK_EQ(o.high_ticks, 0);
  o = bridge_output(-2500, t800, true, false);
  CHECK(o.enable);
  CHECK(o.reverse);
  CHECK_EQ(o.high_ticks, 200);
  o = bridge_output(2500, t800, true, false);
  CHECK(!o.reverse);
}

TEST(watchdog_expires_exactly_at_the_timeout) {
  CommandWatchdog w;
  w.set_timeout_ms(100);
  CHECK(!w.fresh(0));            // never fed
  CHECK(!w.poll_trip(5000000));  // and not a trip
  w.feed(1000);
  CHECK(w.fresh(100999));
  CHECK(!w.poll_trip(100999));
  CHECK(!w.fresh(101000));
  CHECK(w.poll_trip(101000));
  CHECK(!w.poll_trip(101001));  // once
  CHECK(w.tripped());
  w.feed(200000);
  CHECK(!w.tripped());
  CHECK(w.fresh(200001));
}

TEST(watchdog_survives_the_micros_wrap) {
  CommandWatchdog w;
  w.set_timeout_ms(50);
  w.feed(0xFFFFF000UL);
  CHECK(w.fresh(0x00000010UL));  // 4112 us later, across the wrap
  CHECK(!w.poll_trip(0x00000010UL));
  CHECK(w.poll_trip((uint32_t)(0xFFFFF000UL + 50000UL)));
}

TEST(config_clamped_to_the_limits) {
  proto::Config in = boot_config(), out = boot_config();
  in.watchdog_ms = 1;
  in.feedback_period_us = 50;
  in.pwm_hz = 1000;
  CHECK_EQ(clamp_config(in, out), proto::ConfigResult::CLAMPED);
  CHECK_EQ(out.watchdog_ms, fw::kWatchdogMsMin);
  CHECK_EQ(out.feedback_period_us, fw::kFeedbackUsMin);
  CHECK_EQ(out.pwm_hz, fw::kPwmHzMin);
  in = boot_config();
  in.watchdog_ms = 60000;
  in.pwm_hz = 100000;
  CHECK_EQ(clamp_config(in, out), proto::ConfigResult::CLAMPED);
  CHECK_EQ(out.watchdog_ms, fw::kWatchdogMsMax);
  CHECK_EQ(out.pwm_hz, fw::kPwmHzMax);
  in = boot_config();
  in.watchdog_ms = 250;
  CHECK_EQ(clamp_config(in, out), proto::ConfigResult::OK);
  CHECK_EQ(out.watchdog_ms, 250);
}

TEST(config_zero_cpr_rejected_and_nothing_changes) {
  proto::Config in = boot_config(), out = boot_config();
  out.watchdog_ms = 333;
  in.steer_cpr = 0;
  in.watchdog_ms = 50;
  CHECK_EQ(clamp_config(in, out), proto::ConfigResult::REJECTED);
  CHECK_EQ(out.watchdog_ms, 333);
}
