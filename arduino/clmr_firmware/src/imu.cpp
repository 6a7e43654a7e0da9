#include "imu.h"

#include <string.h>

#include "hal.h"
#include "imu_regs.h"
#include "protocol/clmr_protocol.h"

namespace {

namespace ImuFault = clmr::proto::ImuFault;

// FS_SEL / AFS_SEL of the protocol's full scales: +-250 deg/s << FS_SEL, +-2 g << AFS_SEL
constexpr uint8_t fs_sel(uint16_t full, uint16_t base) {
  return full == base ? 0 : full == 2 * base ? 1 : full == 4 * base ? 2 : full == 8 * base ? 3 : 0xFF;
}
constexpr uint8_t kFsSel = fs_sel(clmr::proto::IMU_GYRO_FULL_SCALE_DPS, 250);
constexpr uint8_t kAfsSel = fs_sel(clmr::proto::IMU_ACCEL_FULL_SCALE_G, 2);
static_assert(kFsSel <= 3 && kAfsSel <= 3, "the protocol's IMU full scales are not the part's ranges");
constexpr uint8_t kSmplrtDiv = (uint8_t)(CLMR_IMU_GYRO_OUTPUT_HZ_DLPF / 1000 - 1);  // 1 kHz: read at 500 Hz

// register, value: written in this order after the probe
const uint8_t kConfigWrites[][2] = {
    {CLMR_IMU_PWR_MGMT_1, CLMR_IMU_PWR_CLKSEL_PLL_GYRO_X},  // awake
    {CLMR_IMU_SMPLRT_DIV, kSmplrtDiv},
    {CLMR_IMU_CONFIG, CLMR_IMU_DLPF_42HZ},
    {CLMR_IMU_GYRO_CONFIG, (uint8_t)(kFsSel << CLMR_IMU_FS_SHIFT)},
    {CLMR_IMU_ACCEL_CONFIG, (uint8_t)(kAfsSel << CLMR_IMU_FS_SHIFT)},
};
constexpr uint8_t kConfigSteps = sizeof kConfigWrites / sizeof kConfigWrites[0];

bool known_part(uint8_t who) {
  return who == CLMR_IMU_WHO_MPU6050 || who == CLMR_IMU_WHO_MPU6500 || who == CLMR_IMU_WHO_MPU9250 ||
         who == CLMR_IMU_WHO_ICM20600 || who == CLMR_IMU_WHO_ICM20602 || who == CLMR_IMU_WHO_ICM20608 ||
         who == CLMR_IMU_WHO_ICM20689;
}

int16_t be16(const uint8_t* p) { return (int16_t)(uint16_t)(((uint16_t)p[0] << 8) | p[1]); }

bool saturated(int16_t v) { return v == INT16_MIN || v == INT16_MAX; }

// sum / n rounded to nearest, halves away from zero
int16_t mean(int32_t sum, uint8_t n) {
  const int32_t half = n / 2;
  return (int16_t)(sum >= 0 ? (sum + half) / n : -((-sum + half) / n));
}

}  // namespace

void Imu::begin(uint32_t now_us) {
  *this = Imu();
  step_ = kProbe;
  next_us_ = now_us;
}

bool Imu::start_step(uint32_t now_us) {
  uint8_t tx[2];
  bool ok = false;
  switch (step_) {
    case kProbe:
      tx[0] = CLMR_IMU_WHO_AM_I;
      ok = hal::i2c_start(CLMR_IMU_ADDR, tx, 1, 1);
      break;
    case kConfig:
      ok = hal::i2c_start(CLMR_IMU_ADDR, kConfigWrites[config_index_], 2, 0);
      break;
    case kSample:
      tx[0] = CLMR_IMU_ACCEL_XOUT_H;
      ok = hal::i2c_start(CLMR_IMU_ADDR, tx, 1, CLMR_IMU_BURST_BYTES);
      break;
    default: break;
  }
  if (ok) {
    busy_ = true;
    started_us_ = now_us;
  }
  return ok;
}

uint8_t Imu::poll(uint32_t now_us, bool may_start) {
  if (busy_) {
    const hal::I2cState s = hal::i2c_state();
    if (s == hal::kI2cBusy) {
      if ((uint32_t)(now_us - started_us_) < kImuTimeoutUs) return 0;
      hal::i2c_abort();
      busy_ = false;
      return lost(now_us);
    }
    busy_ = false;
    if (s != hal::kI2cDone) return lost(now_us);
    return finish_step(hal::i2c_rx(), now_us);
  }
  if (!may_start) return 0;
  switch (step_) {
    case kWaitRetry:
      if ((int32_t)(now_us - next_us_) < 0) return 0;
      step_ = kProbe;
      start_step(now_us);
      return 0;
    case kSample:
      if ((int32_t)(now_us - next_us_) < 0) return 0;
      next_us_ += kImuSamplePeriodUs;
      if ((int32_t)(now_us - next_us_) >= 0) {  // a whole period late: skip to the grid's next point
        next_us_ += ((now_us - next_us_) / kImuSamplePeriodUs + 1) * kImuSamplePeriodUs;
      }
      start_step(now_us);
      return 0;
    case kProbe:
    case kConfig: start_step(now_us); return 0;
    default: return 0;
  }
}

uint8_t Imu::finish_step(const uint8_t* rx, uint32_t now_us) {
  switch (step_) {
    case kProbe:
      if (!known_part(rx[0])) {
        step_ = kAbsent;  // someone else at the address: given up
        present_ = false;
        return (uint8_t)ImuFault::WHO_AM_I;
      }
      answered_ = true;
      step_ = kConfig;
      config_index_ = 0;
      start_step(now_us);
      return 0;
    case kConfig:
      if (++config_index_ < kConfigSteps) {
        start_step(now_us);
        return 0;
      }
      present_ = true;
      same_ = 0;
      step_ = kSample;
      next_us_ = now_us + kImuSamplePeriodUs;
      return 0;
    case kSample: return on_burst(rx);
    default: return 0;
  }
}

uint8_t Imu::lost(uint32_t now_us) {
  if (!answered_) {  // never answered since boot: no part fitted, not a fault
    step_ = kAbsent;
    return 0;
  }
  present_ = false;
  step_ = kWaitRetry;
  next_us_ = now_us + kImuRetryUs;
  return (uint8_t)ImuFault::NO_ACK;
}

uint8_t Imu::on_burst(const uint8_t* rx) {
  if (memcmp(rx, last_, CLMR_IMU_BURST_BYTES) == 0) {
    if (same_ < kImuStuckSamples) ++same_;
  } else {
    same_ = 0;
    memcpy(last_, rx, CLMR_IMU_BURST_BYTES);
  }
  if (same_ >= kImuStuckSamples) return (uint8_t)ImuFault::STUCK;  // dead data: not summed
  const int16_t v[3] = {be16(rx + CLMR_IMU_BURST_GYRO_Z), be16(rx + CLMR_IMU_BURST_ACCEL_X),
                        be16(rx + CLMR_IMU_BURST_ACCEL_Y)};
  if (count_ < 0xFF) {  // more than 255 samples (a feedback period over 0.5 s): the first 255
    for (uint8_t i = 0; i < 3; ++i) sum_[i] += v[i];
    ++count_;
  }
  return saturated(v[0]) || saturated(v[1]) || saturated(v[2]) ? (uint8_t)ImuFault::SATURATED : 0;
}

void Imu::take(int16_t& gyro_z, int16_t& accel_x, int16_t& accel_y, uint8_t& samples) {
  samples = count_;
  gyro_z = count_ ? mean(sum_[0], count_) : 0;
  accel_x = count_ ? mean(sum_[1], count_) : 0;
  accel_y = count_ ? mean(sum_[2], count_) : 0;
  sum_[0] = sum_[1] = sum_[2] = 0;
  count_ = 0;
}
