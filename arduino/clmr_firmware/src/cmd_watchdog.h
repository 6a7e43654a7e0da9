// Command watchdog: motors off and a fault when no valid COMMAND arrived within the timeout.
// Times are micros() readings; the unsigned difference handles the 71-minute wrap.
#pragma once

#include <stdint.h>

class CommandWatchdog {
 public:
  void set_timeout_ms(uint16_t ms) { timeout_us_ = (uint32_t)ms * 1000UL; }
  uint32_t timeout_us() const { return timeout_us_; }
  // A valid COMMAND arrived at now_us.
  void feed(uint32_t now_us);
  // Forget the last command (new session): expired, but not a trip.
  void disarm() { fed_ = false; tripped_ = false; }
  // True while commands are fresh. A stale feed becomes a trip once (poll returns true then).
  bool fresh(uint32_t now_us) const { return fed_ && (uint32_t)(now_us - last_us_) < timeout_us_; }
  // Call often: returns true exactly once when a fed watchdog expires.
  bool poll_trip(uint32_t now_us);
  bool tripped() const { return tripped_; }
  uint32_t last_feed_us() const { return last_us_; }

 private:
  uint32_t timeout_us_ = 200000UL;
  uint32_t last_us_ = 0;
  bool fed_ = false;
  bool tripped_ = false;
};
