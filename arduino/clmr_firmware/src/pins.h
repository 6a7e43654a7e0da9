/* Pin map of the Mega 2560 board: the one place that names a pin.
 *
 * Two H-bridges driven PWM + DIR + EN (BTS7960/IBT-2 with a DIR inverter, Cytron MD10C, or
 * L298N with ENx = PWM and INx = DIR / !DIR), two quadrature encoders whose A and B channels
 * both interrupt on every edge (4x decoding: the drive's on INT4/INT5, the steering's on pin
 * change interrupts PCINT4/PCINT5), a normally-closed e-stop loop, battery sense through a
 * divider, an optional steering potentiometer, and an I2C IMU (imu_regs.h) on the TWI pins 20/21.
 * arduino/README.md has the wiring table. A normally-open reset push-button to GND (pull-up)
 * asks for an e-stop reset.
 *
 * Given up for this map: other I2C devices at the IMU's address, analogWrite() on pins 6, 7, 8
 * (Timer 4 runs the fast PWM), 10, 11 (the steering encoder) and 44, 45, 46 (Timer 5 is the idle
 * tick), the Servo library (it wants Timers 1, 3, 4, 5), attachInterrupt() (the firmware owns
 * INT4, INT5 and PCINT0), Serial/Serial1 (the firmware drives USART0/1 itself: uart.h), Wire (the
 * firmware drives the TWI itself: hal_avr.cpp). Pins 50-53 and 12 (port B's other PCINT pins)
 * stay free for SPI or plain I/O but never as pin-change interrupts.
 *
 * Plain C so that the simulation harness (arduino/harness/) includes the same table.
 */
#ifndef CLMR_PINS_H
#define CLMR_PINS_H

enum clmr_pin {
  /* Arduino pin numbers */
  CLMR_PIN_DRIVE_ENC_A = 2,   /* PE4 / INT4 */
  CLMR_PIN_DRIVE_ENC_B = 3,   /* PE5 / INT5 */
  CLMR_PIN_STEER_ENC_A = 10,  /* PB4 / PCINT4 */
  CLMR_PIN_STEER_ENC_B = 11,  /* PB5 / PCINT5 */
  CLMR_PIN_IMU_SCL = 21,      /* PD0 / SCL: the IMU (imu_regs.h), 400 kHz, external pull-ups */
  CLMR_PIN_IMU_SDA = 20,      /* PD1 / SDA */
  CLMR_PIN_DRIVE_PWM = 6,     /* PH3 / OC4A */
  CLMR_PIN_STEER_PWM = 7,     /* PH4 / OC4B */
  CLMR_PIN_DRIVE_DIR = 22,    /* PA0, high = forward (positive duty) */
  CLMR_PIN_STEER_DIR = 23,    /* PA1, high = positive steering duty */
  CLMR_PIN_DRIVE_EN = 24,     /* PA2, high = bridge enabled; low = outputs off (coast) */
  CLMR_PIN_STEER_EN = 25,     /* PA3 */
  CLMR_PIN_ESTOP = 26,        /* PA4, pull-up; the NC loop to GND holds it low, open = e-stop */
  CLMR_PIN_RESET_BUTTON = 27, /* PA5, pull-up; a normally-open push-button to GND, low = pressed */
  CLMR_PIN_STATUS_LED = 13,   /* PB7, on while armed */
  CLMR_ADC_BATTERY = 0,       /* A0 (PF0), battery through the divider below */
  CLMR_ADC_STEER_POT = 1,     /* A1 (PF1), steering potentiometer wiper */
  /* Serial1 (18 = TX1, 19 = RX1) goes to the ESP32: divide TX1 down to 3.3 V. */

  /* The same pins as port bits (interrupt handlers, simulation harness) */
  CLMR_PORT_DRIVE_ENC = 'E', CLMR_BIT_DRIVE_ENC_A = 4, CLMR_BIT_DRIVE_ENC_B = 5,
  CLMR_PORT_STEER_ENC = 'B', CLMR_BIT_STEER_ENC_A = 4, CLMR_BIT_STEER_ENC_B = 5,
  CLMR_PORT_IMU = 'D', CLMR_BIT_IMU_SCL = 0, CLMR_BIT_IMU_SDA = 1,
  CLMR_PORT_PWM = 'H', CLMR_BIT_DRIVE_PWM = 3, CLMR_BIT_STEER_PWM = 4,
  CLMR_PORT_BRIDGE = 'A', CLMR_BIT_DRIVE_DIR = 0, CLMR_BIT_STEER_DIR = 1,
  CLMR_BIT_DRIVE_EN = 2, CLMR_BIT_STEER_EN = 3, CLMR_BIT_ESTOP = 4, CLMR_BIT_RESET_BUTTON = 5,

  /* ADC: 10 bits of the AVcc reference, V_adc = ADC * CLMR_ADC_REF_MV / CLMR_ADC_COUNTS */
  CLMR_ADC_REF_MV = 5000,
  CLMR_ADC_COUNTS = 1024,
  /* Battery divider 20k over 10k: V_bat = V_adc * 30 / 10 (15 V full scale) */
  CLMR_BATTERY_DIVIDER_X10 = 30,
  CLMR_HAS_STEER_POT = 1,     /* 0: Feedback.steer_sensor reports 0xFFFF (none) */
  CLMR_HAS_RESET_BUTTON = 1   /* 0: no reset button fitted (Capabilities.RESET_BUTTON clear) */
};

#endif
