// The IMU driver's logic (imu_regs.h: the part): probe, configuration, sampling every
// kImuSamplePeriodUs over hal.h's I2C transactions, the sums for Feedback's means, and the fault
// checks (no ACK, stuck, saturated). Never blocks: one transaction at a time, advanced by poll().
//
// - Probe at boot: WHO_AM_I read; no ACK: no IMU fitted (present() stays false, no fault, never
//   retried); an unknown identity: ImuFault::WHO_AM_I, given up. Then PWR_MGMT_1 (awake, PLL
//   clock), SMPLRT_DIV, CONFIG (DLPF 42 Hz), GYRO_CONFIG and ACCEL_CONFIG (the full scales of the
//   protocol's IMU_* constants); present() once all are acknowledged.
// - Sampling: a 14-byte burst (ACCEL_XOUT_H .. GYRO_ZOUT_L) every kImuSamplePeriodUs on a fixed
//   grid (a late loop skips samples, never bunches them); gyro z, accel x and accel y are summed.
// - Faults (poll() returns the ImuFault to raise, 0 none): a transaction not acknowledged, or not
//   done within kImuTimeoutUs (the bus aborted): NO_ACK, then a new probe every kImuRetryUs until
//   the part answers again (configured again, sampling resumes); the 14 bytes identical for
//   kImuStuckSamples samples in a row: STUCK (those samples are not summed: the data are dead);
//   gyro z, accel x or accel y at -32768 or 32767: SATURATED (the sample is still summed).
#pragma once

#include <stdint.h>

constexpr uint32_t kImuSamplePeriodUs = 2000;  // 500 Hz
constexpr uint32_t kImuTimeoutUs = 2000;       // a 14-byte burst takes ~0.45 ms at 400 kHz
constexpr uint32_t kImuRetryUs = 100000;       // a lost part probed again every 100 ms
constexpr uint8_t kImuStuckSamples = 100;      // 0.2 s of identical bursts

class Imu {
 public:
  void begin(uint32_t now_us);
  // The ImuFault seen now (0 none). may_start false: no new transaction starts now (a due one waits
  // for the next poll that allows it; the grid is kept), so that the caller can keep the TWI's
  // interrupts off an instant that must be on time.
  uint8_t poll(uint32_t now_us, bool may_start = true);
  bool present() const { return present_; }
  bool fitted() const { return answered_; }  // a known part answered at boot (Capabilities.IMU)
  bool starting() const { return step_ == kProbe || step_ == kConfig; }
  // The means since the last take() (rounded to nearest) and how many samples they hold (0: none,
  // the means 0); starts the next sums.
  void take(int16_t& gyro_z, int16_t& accel_x, int16_t& accel_y, uint8_t& samples);

 private:
  enum Step : uint8_t { kProbe, kConfig, kSample, kWaitRetry, kAbsent };
  bool start_step(uint32_t now_us);
  uint8_t finish_step(const uint8_t* rx, uint32_t now_us);
  uint8_t lost(uint32_t now_us);
  uint8_t on_burst(const uint8_t* rx);

  Step step_ = kAbsent;
  uint8_t config_index_ = 0;
  bool busy_ = false;
  bool present_ = false;   // configured and sampling (Capabilities.IMU)
  bool answered_ = false;  // the part answered at boot: a later silence is a fault
  uint32_t started_us_ = 0, next_us_ = 0;
  int32_t sum_[3] = {0, 0, 0};  // gyro z, accel x, accel y
  uint8_t count_ = 0;
  uint8_t last_[14] = {0};
  uint8_t same_ = 0;
};
