/* Register map of the IMU: InvenSense MPU-6050 (register map rev. 4.2), the default part; the
 * ICM-20600 / ICM-2060x and MPU-6500 / MPU-9250 keep these addresses and bits for what the
 * firmware uses (they differ in WHO_AM_I only). The one place that names a register.
 *
 * Plain C so that the simulation harness (arduino/harness/, its I2C model of the part) includes
 * the same table. Multi-byte outputs are big-endian (the _H register first), two's complement.
 */
#ifndef CLMR_IMU_REGS_H
#define CLMR_IMU_REGS_H

enum clmr_imu {
  CLMR_IMU_ADDR = 0x68,          /* 7-bit I2C address with AD0 low (0x69 with AD0 high) */

  /* registers */
  CLMR_IMU_SMPLRT_DIV = 0x19,    /* sample rate = gyro output rate / (1 + SMPLRT_DIV) */
  CLMR_IMU_CONFIG = 0x1A,        /* bits 2..0 DLPF_CFG */
  CLMR_IMU_GYRO_CONFIG = 0x1B,   /* bits 4..3 FS_SEL */
  CLMR_IMU_ACCEL_CONFIG = 0x1C,  /* bits 4..3 AFS_SEL */
  CLMR_IMU_INT_STATUS = 0x3A,
  CLMR_IMU_ACCEL_XOUT_H = 0x3B,  /* ACCEL_X, _Y, _Z, TEMP, GYRO_X, _Y, _Z: 14 bytes from here */
  CLMR_IMU_ACCEL_YOUT_H = 0x3D,
  CLMR_IMU_ACCEL_ZOUT_H = 0x3F,
  CLMR_IMU_TEMP_OUT_H = 0x41,
  CLMR_IMU_GYRO_XOUT_H = 0x43,
  CLMR_IMU_GYRO_ZOUT_H = 0x47,
  CLMR_IMU_USER_CTRL = 0x6A,
  CLMR_IMU_PWR_MGMT_1 = 0x6B,    /* reset value 0x40: asleep */
  CLMR_IMU_WHO_AM_I = 0x75,

  /* the burst the firmware reads: ACCEL_XOUT_H .. GYRO_ZOUT_L, and the offsets in it */
  CLMR_IMU_BURST_BYTES = 14,
  CLMR_IMU_BURST_ACCEL_X = 0, CLMR_IMU_BURST_ACCEL_Y = 2, CLMR_IMU_BURST_GYRO_Z = 12,

  /* bits and field values */
  CLMR_IMU_PWR_SLEEP = 0x40,
  CLMR_IMU_PWR_CLKSEL_PLL_GYRO_X = 0x01,  /* the datasheet's recommended clock (more stable) */
  CLMR_IMU_FS_SHIFT = 3,                  /* FS_SEL, AFS_SEL: bits 4..3 */
  CLMR_IMU_DLPF_42HZ = 3,                 /* gyro 42 Hz (4.8 ms), accel 44 Hz; gyro output 1 kHz */
  CLMR_IMU_GYRO_OUTPUT_HZ_DLPF = 1000,    /* gyro output rate with the DLPF on */

  /* WHO_AM_I of the parts of the class (the firmware accepts any of them) */
  CLMR_IMU_WHO_MPU6050 = 0x68,
  CLMR_IMU_WHO_MPU6500 = 0x70,
  CLMR_IMU_WHO_MPU9250 = 0x71,
  CLMR_IMU_WHO_ICM20600 = 0x11,
  CLMR_IMU_WHO_ICM20602 = 0x12,
  CLMR_IMU_WHO_ICM20608 = 0xAF,
  CLMR_IMU_WHO_ICM20689 = 0x98
};

#endif
