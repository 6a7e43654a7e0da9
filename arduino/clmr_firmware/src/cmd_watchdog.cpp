#include "cmd_watchdog.h"

void CommandWatchdog::feed(uint32_t now_us) {
  last_us_ = now_us;
  fed_ = true;
  tripped_ = false;
}

bool CommandWatchdog::poll_trip(uint32_t now_us) {
  if (!fed_ || fresh(now_us)) return false;
  fed_ = false;
  tripped_ = true;
  return true;
}
