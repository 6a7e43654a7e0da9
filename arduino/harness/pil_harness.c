/* Processor-in-the-loop harness: the real firmware ELF on a simulated ATmega2560 (libsimavr).
 *
 *   pil_harness FIRMWARE.elf [--speed X] [--battery-mv MV] [--steer-mv MV] [--uart1-pty] [--bridge-bytes N]
 *
 * UART0 is a pseudo-terminal (the host link, as the Mega's USB serial port). UART1 (the ESP32
 * link) is captured, and with --uart1-pty also a pseudo-terminal of its own. The control
 * channel is stdin/stdout, one command a line, one reply line each ("ok ..." or "err ...");
 * the first line printed is "uart <pty path>", then with --uart1-pty "uart1 <pty path>". The
 * CPU is held until "go" so that the host can open the ptys first. --speed 1 (the default)
 * paces simulated time to the wall clock, 0 runs free. Commands (times in simulated time):
 *
 *   go                      start the CPU
 *   time                    ok <cycle> <us>
 *   run US                  run US microseconds, then: ok <cycle>
 *   enc CH N PERIOD_US      queue N quadrature edges (signed: + = A leads B) on encoder CH
 *                           (0 drive, 1 steer), one every PERIOD_US; ok
 *   encspan CH N SPAN_US MIN_US  queue N more edges and spread all pending ones over SPAN_US,
 *                           never closer than MIN_US (the closed loop's plant); ok
 *   encq                    ok <pending0> <pending1> <emitted0> <emitted1>
 *   pwm                     duty since the last pwm/measure:
 *                           ok <cycle> <duty0> <duty1> <dir0> <dir1> <en0> <en1> <fall0> <fall1>
 *                              <level0> <level1> <hz0> <hz1>
 *                           (hz: whole periods between the window's first and last rising edge)
 *   measure US              open a window now, reply like pwm after US microseconds
 *   en                      ok <fall0> <rise0> <fall1> <rise1>: cycles of the last falling and
 *                           rising edge of each bridge's EN pin (0: none yet)
 *   rx                      ok <cycle the firmware took the last 0x00 byte from UART0> <bytes into
 *                           UART0> <bytes the firmware took>
 *   out                     ok <cycle of the last write to OCR4A (the drive duty)>
 *   uart1                   ok <hex of the bytes UART1 sent since the last uart1>
 *   peek ADDR               ok <data-space byte at ADDR>
 *   pin PORT BIT LEVEL      drive an input pin (e.g. pin A 4 1 opens the e-stop loop): ok <cycle>
 *   press US                press the reset button (its pin low) for US microseconds: ok <cycle>
 *   reset                   an external reset (the DTR pulse of a port open, a power cycle): the
 *                           CPU restarts from address 0, the EEPROM and the driven pins are kept;
 *                           queued encoder edges and the bridge's bytes are lost: ok <cycle>
 *   flood BPS [US]          garbage (random bytes) offered into UART0 at BPS bytes per second (0:
 *                           off), for US microseconds (default: until the next flood): ok
 *   floodq                  ok <garbage bytes offered> <taken into the bridge> <host bytes into the
 *                           bridge> <bytes in the bridge now>
 *   adc CH MV               set an ADC input voltage
 *   prof ADDR               profile calls to the code at byte address ADDR (a symbol)
 *   profq                   ok <calls> <min> <median> <max> <sum> (cycles from entry to return)
 *   resets                  ok <number of MCU resets seen>
 *   quit                    exit
 *
 * The host link: the pty's bytes pass through a bridge (--bridge-bytes, a USB-serial chip's buffer)
 * before UART0's receiver, which takes them at the wire rate (simavr: 11 bit times a byte at
 * 1 Mbaud, 90.9 kB/s); the flood's garbage enters the same bridge, in order of arrival, so the
 * host's bytes queue behind it, as behind a USB-serial chip. The bridge holds up to --bridge-bytes of
 * each: beyond, the host's bytes wait in the pty and the garbage is dropped (as sim/device/mcu_rx.py). The firmware's own ring then overruns when its loop takes fewer bytes than arrive.
 *
 * The pin numbers come from the firmware's own pin map (pins.h).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <poll.h>
#include <sched.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <time.h>
#include <unistd.h>

#include "avr_adc.h"
#include "avr_ioport.h"
#include "avr_twi.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_time.h"
#include "uart_pty.h"

#include "../clmr_firmware/src/imu_regs.h"
#include "../clmr_firmware/src/pins.h"

DEFINE_FIFO(uint16_t, uart_fifo); /* the UART's receive FIFO (avr_uart.h): its isfull() */
/* libsimavrparts' pty pump (exported, not in uart_pty.h): restarts the host's flow into the bridge */
avr_cycle_count_t uart_pty_flush_timer(struct avr_t *avr, avr_cycle_count_t when, void *param);

#define F_CPU_HZ 16000000UL
/* Mega 2560 data-space addresses of the registers the harness watches */
#define REG_PORTA 0x22 /* DIR, EN outputs and the e-stop input (re-driven after each write) */
#define REG_OCR4AL 0xA8 /* drive PWM compare: the command-to-output latency */
#define REG_PORTB 0x25 /* the status LED's port, also the steering encoder's inputs (re-driven) */

static avr_t *avr;
static uart_pty_t pty, pty1;
static void after_reset(void);
static FILE *ctl; /* control replies (the real stdout; fd 1 is pointed at stderr) */

/* ---------- PWM measurement on the two OC pins ---------- */
typedef struct {
  int level;
  avr_cycle_count_t last_change, last_fall, high, rises, first_rise, last_rise;
} pwm_ch_t;
static pwm_ch_t pwm[2];
static avr_cycle_count_t win_start;

static void pwm_edge(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  pwm_ch_t *c = param;
  int lvl = value ? 1 : 0;
  if (lvl == c->level) return;
  if (c->level) c->high += avr->cycle - c->last_change;
  if (!lvl) {
    c->last_fall = avr->cycle;
  } else {
    if (!c->rises) c->first_rise = avr->cycle;
    c->last_rise = avr->cycle;
    c->rises++;
  }
  c->level = lvl;
  c->last_change = avr->cycle;
}

static void pwm_report(void) {
  avr_cycle_count_t now = avr->cycle, span = now - win_start;
  double duty[2], hz[2];
  for (int i = 0; i < 2; i++) {
    avr_cycle_count_t high = pwm[i].high;
    if (pwm[i].level) high += now - pwm[i].last_change;
    duty[i] = span ? (double)high / (double)span : 0.0;
    /* whole periods between the first and the last rising edge: no +-1 edge count over the window */
    avr_cycle_count_t periods = pwm[i].rises > 1 ? pwm[i].rises - 1 : 0;
    hz[i] = periods ? (double)periods * F_CPU_HZ / (double)(pwm[i].last_rise - pwm[i].first_rise) : 0.0;
    pwm[i].high = 0;
    pwm[i].rises = 0;
    pwm[i].last_change = now;
  }
  win_start = now;
  uint8_t pa = avr->data[REG_PORTA];
  fprintf(ctl, "ok %llu %.6f %.6f %d %d %d %d %llu %llu %d %d %.1f %.1f\n", (unsigned long long)now,
          duty[0], duty[1], (pa >> CLMR_BIT_DRIVE_DIR) & 1, (pa >> CLMR_BIT_STEER_DIR) & 1,
          (pa >> CLMR_BIT_DRIVE_EN) & 1, (pa >> CLMR_BIT_STEER_EN) & 1,
          (unsigned long long)pwm[0].last_fall, (unsigned long long)pwm[1].last_fall, pwm[0].level,
          pwm[1].level, hz[0], hz[1]);
}

/* ---------- quadrature edge injection ---------- */
typedef struct {
  char port;
  int bit_a, bit_b;
  int phase;               /* index in the Gray sequence 00, 10, 11, 01 (A, B) */
  long long pending;       /* signed edges still to emit */
  long long emitted;       /* signed edges emitted */
  double period, carry;    /* cycles between edges, fractional remainder */
  int active;
} enc_t;
static enc_t enc[2] = {
    {CLMR_PORT_DRIVE_ENC, CLMR_BIT_DRIVE_ENC_A, CLMR_BIT_DRIVE_ENC_B, 2, 0, 0, 0, 0, 0},
    {CLMR_PORT_STEER_ENC, CLMR_BIT_STEER_ENC_A, CLMR_BIT_STEER_ENC_B, 2, 0, 0, 0, 0, 0},
};
static const int gray_a[4] = {0, 1, 1, 0}, gray_b[4] = {0, 0, 1, 1};

/* Pins the harness drives from outside, per port A..L: simavr lets a PORT bit (the pull-up of an
 * input) win over the outside level on every PORT write, so the driven levels are re-applied
 * after each write to PORTA (the firmware writes PORTA all the time) and to PORTB (the status LED
 * shares it with the steering encoder; PORTE, the drive encoder's, is written only in setup). */
static uint8_t driven_mask[12], driven_level[12];

static void set_pin(char port, int bit, int level) {
  int i = port - 'A';
  if (i >= 0 && i < 12) {
    driven_mask[i] |= (uint8_t)(1u << bit);
    if (level) driven_level[i] |= (uint8_t)(1u << bit);
    else driven_level[i] &= (uint8_t)~(1u << bit);
  }
  avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port), bit), level ? 1 : 0);
}

static avr_cycle_count_t button_release(struct avr_t *a, avr_cycle_count_t when, void *param) {
  (void)a;
  (void)when;
  (void)param;
  set_pin(CLMR_PORT_BRIDGE, CLMR_BIT_RESET_BUTTON, 1);
  return 0;
}

/* The bridges' EN pins (on PORTA): the cycle of the last falling and rising edge of each */
static avr_cycle_count_t en_fall[2], en_rise[2];
static uint8_t porta_written;

static void en_edges(uint8_t v) {
  static const int bits[2] = {CLMR_BIT_DRIVE_EN, CLMR_BIT_STEER_EN};
  for (int i = 0; i < 2; i++) {
    int was = (porta_written >> bits[i]) & 1, now = (v >> bits[i]) & 1;
    if (was && !now) en_fall[i] = avr->cycle;
    if (!was && now) en_rise[i] = avr->cycle;
  }
  porta_written = v;
}

static void port_write(struct avr_t *a, avr_io_addr_t addr, uint8_t v, void *param) {
  (void)a;
  (void)addr;
  char port = (char)(intptr_t)param;
  if (port == CLMR_PORT_BRIDGE) en_edges(v);
  int i = port - 'A';
  for (int bit = 0; bit < 8; bit++)
    if (driven_mask[i] & (1u << bit))
      avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(port), bit), (driven_level[i] >> bit) & 1);
}

static void enc_apply(enc_t *e) {
  set_pin(e->port, e->bit_a, gray_a[e->phase]);
  set_pin(e->port, e->bit_b, gray_b[e->phase]);
}

static avr_cycle_count_t enc_next_delay(enc_t *e) {
  double d = e->period + e->carry;
  avr_cycle_count_t whole = (avr_cycle_count_t)d;
  if (whole < 1) whole = 1;
  e->carry = d - (double)whole;
  return whole;
}

static avr_cycle_count_t enc_tick(struct avr_t *a, avr_cycle_count_t when, void *param) {
  (void)a;
  enc_t *e = param;
  if (e->pending == 0) {
    e->active = 0;
    return 0;
  }
  int step = e->pending > 0 ? 1 : -1;
  /* one edge: only A or only B changes between neighbouring Gray states */
  int next = (e->phase + step + 4) % 4;
  int a_changes = gray_a[next] != gray_a[e->phase];
  e->phase = next;
  if (a_changes) set_pin(e->port, e->bit_a, gray_a[e->phase]);
  else set_pin(e->port, e->bit_b, gray_b[e->phase]);
  e->pending -= step;
  e->emitted += step;
  if (e->pending == 0) {
    e->active = 0;
    return 0;
  }
  return when + enc_next_delay(e);
}

/* ---------- the IMU: an I2C slave model of the MPU-6050 (imu_regs.h) on the TWI ---------- */
/* simavr's TWI master sends START (with the address byte), WRITE and READ messages and expects the
 * slave's ACK or data back at once. The part: a register file, a pointer set by the first byte
 * written and incremented by every byte moved, its reset values (asleep, WHO_AM_I 0x68). While
 * asleep its output registers read 0. Every burst read from ACCEL_XOUT_H flips the lowest bit of
 * accel z (a stand-in for the noise of a real part, which the firmware's stuck check relies on),
 * unless the model is told to be stuck. */
static struct {
  uint8_t regs[128];
  uint8_t ptr;
  int selected, pointer_next;
  int nack, stuck;
  unsigned bursts;
  avr_irq_t *irq;
} imu;

static void imu_put16(uint8_t reg, int v) {
  imu.regs[reg] = (uint8_t)((unsigned)v >> 8);
  imu.regs[reg + 1] = (uint8_t)v;
}

static int imu_awake(void) { return !(imu.regs[CLMR_IMU_PWR_MGMT_1] & CLMR_IMU_PWR_SLEEP); }

static void imu_reply(uint8_t msg, uint8_t addr, uint8_t data) {
  avr_raise_irq(imu.irq + TWI_IRQ_INPUT, avr_twi_irq_msg(msg, addr, data));
}

static void imu_bus(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  (void)param;
  avr_twi_msg_irq_t m;
  m.u.v = value;
  const uint8_t msg = m.u.twi.msg, addr = m.u.twi.addr, data = m.u.twi.data;
  if (msg & TWI_COND_STOP) imu.selected = 0;
  if (msg & TWI_COND_START) {
    imu.selected = !imu.nack && (addr >> 1) == CLMR_IMU_ADDR;
    if (!imu.selected) return;
    imu.pointer_next = !(addr & 1);  /* SLA+W: the register pointer comes first */
    if ((addr & 1) && imu.ptr == CLMR_IMU_ACCEL_XOUT_H) {
      ++imu.bursts;
      if (imu_awake() && !imu.stuck) imu.regs[CLMR_IMU_ACCEL_ZOUT_H + 1] ^= 1;
    }
    imu_reply(TWI_COND_ACK, addr, 1);
    return;
  }
  if (!imu.selected) return;
  if (msg & TWI_COND_WRITE) {
    imu_reply(TWI_COND_ACK, addr, 1);
    if (imu.pointer_next) imu.ptr = data & 0x7F;
    else if (imu.ptr < sizeof imu.regs) imu.regs[imu.ptr++] = data;
    imu.pointer_next = 0;
    imu.ptr &= 0x7F;
  }
  if (msg & TWI_COND_READ) {
    const uint8_t r = imu.ptr;
    const int output = r >= CLMR_IMU_ACCEL_XOUT_H && r < CLMR_IMU_ACCEL_XOUT_H + CLMR_IMU_BURST_BYTES;
    imu_reply(TWI_COND_READ, addr, output && !imu_awake() ? 0 : imu.regs[r]);
    imu.ptr = (uint8_t)((r + 1) & 0x7F);
  }
}

static void imu_init(void) {
  static const char *names[2] = {"8>imu.out", "32<imu.in"};
  memset(imu.regs, 0, sizeof imu.regs);
  imu.regs[CLMR_IMU_PWR_MGMT_1] = CLMR_IMU_PWR_SLEEP;
  imu.regs[CLMR_IMU_WHO_AM_I] = CLMR_IMU_WHO_MPU6050;
  imu.irq = avr_alloc_irq(&avr->irq_pool, 0, 2, names);
  avr_irq_register_notify(imu.irq + TWI_IRQ_OUTPUT, imu_bus, NULL);
  avr_connect_irq(imu.irq + TWI_IRQ_INPUT, avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_INPUT));
  avr_connect_irq(avr_io_getirq(avr, AVR_IOCTL_TWI_GETIRQ(0), TWI_IRQ_OUTPUT), imu.irq + TWI_IRQ_OUTPUT);
}

/* ---------- the host link's bridge (USB-serial chip) and the garbage flood ---------- */
/* a USB-serial chip's buffer: the host's bytes wait in the pty beyond it (sim/device/pil_board.py passes
 * sim.device.mcu_rx.CHAIN_BYTES, the SIL device's) */
static unsigned bridge_bytes = 128;
#define BRIDGE_RING 4096       /* storage: a flush of uart_pty may pass the limit by a few bytes */
#define FLOOD_TICK_US 50
static uint8_t br_buf[BRIDGE_RING], br_from_host[BRIDGE_RING];
static unsigned br_head, br_tail; /* free-running; length = head - tail */
static unsigned br_host, br_garbage; /* bytes of each in the bridge: up to bridge_bytes of each */
static avr_uart_t *uart0;
static double flood_bps, flood_owed;
static avr_cycle_count_t flood_until; /* 0: until the next flood command */
static unsigned long long flood_offered, flood_taken, host_bridged;
static uint32_t flood_rng = 0x2545F491u;

static unsigned br_len(void) { return br_head - br_tail; }
static int uart0_full(void) { return uart_fifo_isfull(&uart0->input); }

static void br_drain(void) {
  while (br_len() && !uart0_full()) {
    const unsigned i = br_tail++ % BRIDGE_RING;
    if (br_from_host[i]) br_host--;
    else br_garbage--;
    avr_raise_irq(uart0->io.irq + UART_IRQ_INPUT, br_buf[i]);
  }
  if (br_host < bridge_bytes && !pty.xon) { /* room again: let the pty's bytes flow */
    pty.xon = 1;
    avr_cycle_timer_register(avr, 1, uart_pty_flush_timer, &pty);
  }
}

static void br_push(uint8_t b, int from_host) {
  if (br_len() >= BRIDGE_RING) return;
  const unsigned i = br_head++ % BRIDGE_RING;
  br_buf[i] = b;
  br_from_host[i] = (uint8_t)from_host;
  if (from_host) br_host++;
  else br_garbage++;
}

/* a byte from the host's pty (uart_pty): queued behind what the bridge holds */
static void bridge_host_byte(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  (void)param;
  br_push((uint8_t)value, 1);
  host_bridged++;
  if (br_host >= bridge_bytes) pty.xon = 0; /* the host's share is full: the rest waits in the pty */
  br_drain();
}

/* UART0's receiver has room (its FIFO emptied): feed it from the bridge */
static void bridge_uart_xon(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  (void)value;
  (void)param;
  br_drain();
}

static avr_cycle_count_t flood_tick(struct avr_t *a, avr_cycle_count_t when, void *param) {
  (void)a;
  (void)param;
  if (flood_bps <= 0 || (flood_until && when >= flood_until)) {
    flood_bps = 0;
    return 0;
  }
  flood_owed += flood_bps * FLOOD_TICK_US * 1e-6;
  while (flood_owed >= 1.0) {
    flood_owed -= 1.0;
    flood_offered++;
    if (br_garbage >= bridge_bytes) continue; /* its share is full: this garbage never gets in */
    flood_rng ^= flood_rng << 13;
    flood_rng ^= flood_rng >> 17;
    flood_rng ^= flood_rng << 5;
    br_push((uint8_t)flood_rng, 0);
    flood_taken++;
  }
  br_drain();
  return when + (avr_cycle_count_t)(F_CPU_HZ / 1000000UL * FLOOD_TICK_US);
}

static void flood_start(double bps, double us) {
  flood_bps = bps;
  flood_owed = 0;
  flood_until = us > 0 ? avr->cycle + (avr_cycle_count_t)(us * F_CPU_HZ / 1e6) : 0;
  if (bps > 0) avr_cycle_timer_register(avr, 1, flood_tick, NULL);
  else avr_cycle_timer_cancel(avr, flood_tick, NULL);
}

/* ---------- UART watches ----------
 * A byte enters the UART's receive FIFO (uart0_in) possibly long before the firmware takes it:
 * simavr hands it over one byte time per byte. The firmware takes byte k at the k-th entry of
 * the USART0 RX interrupt vector; the cycle at which it takes a frame delimiter is the time a
 * frame is received. */
#define USART0_RX_VECTOR_ADDR (25 * 4) /* byte address of vector 25 on the ATmega2560 */
#define DELIM_RING 256
static avr_cycle_count_t rx_delim_cycle;
static unsigned long long rx_bytes, rx_taken;
static unsigned long long delim_at[DELIM_RING];
static unsigned delim_head, delim_tail;
static void uart0_in(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  (void)param;
  if ((value & 0xFF) == 0 && delim_head - delim_tail < DELIM_RING) delim_at[delim_head++ % DELIM_RING] = rx_bytes;
  rx_bytes++;
}
static void rx_vector_check(void) {
  if (avr->pc != USART0_RX_VECTOR_ADDR) return;
  while (delim_tail != delim_head && delim_at[delim_tail % DELIM_RING] < rx_taken) delim_tail++;
  if (delim_tail != delim_head && delim_at[delim_tail % DELIM_RING] == rx_taken) {
    rx_delim_cycle = avr->cycle;
    delim_tail++;
  }
  rx_taken++;
}

#define U1_CAP 65536
static uint8_t u1_buf[U1_CAP];
static size_t u1_len;
static unsigned long long u1_dropped;
static void uart1_out(struct avr_irq_t *irq, uint32_t value, void *param) {
  (void)irq;
  (void)param;
  if (u1_len < U1_CAP) u1_buf[u1_len++] = (uint8_t)value;
  else u1_dropped++;
}

static avr_cycle_count_t out_cycle;
static void out_write(struct avr_t *a, avr_io_addr_t addr, uint8_t v, void *param) {
  (void)param;
  a->data[addr] = v; /* keep the register's value; the timer module's own watch also runs */
  out_cycle = a->cycle;
}

/* ---------- profiling ---------- */
#define PROF_MAX 100000
static uint32_t prof_addr;
static int prof_on, prof_in;
static uint16_t prof_sp;
static avr_cycle_count_t prof_start;
static uint32_t prof_samples[PROF_MAX];
static size_t prof_n;

static uint16_t sp_now(void) { return (uint16_t)(avr->data[0x5D] | (avr->data[0x5E] << 8)); }

static void prof_step(void) {
  if (!prof_in) {
    if (avr->pc == prof_addr) {
      prof_in = 1;
      prof_sp = sp_now();
      prof_start = avr->cycle;
    }
  } else if (sp_now() > prof_sp) {
    if (prof_n < PROF_MAX) prof_samples[prof_n++] = (uint32_t)(avr->cycle - prof_start);
    prof_in = 0;
  }
}

static int cmp_u32(const void *a, const void *b) {
  uint32_t x = *(const uint32_t *)a, y = *(const uint32_t *)b;
  return x < y ? -1 : x > y;
}

/* ---------- pacing and control ---------- */
static double speed = 1.0;
static struct timespec wall0;
static avr_cycle_count_t cycle0;
static int held = 1;
static unsigned resets;

static double wall_s(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)(t.tv_sec - wall0.tv_sec) + 1e-9 * (double)(t.tv_nsec - wall0.tv_nsec);
}

static void pace_reset(void) {
  clock_gettime(CLOCK_MONOTONIC, &wall0);
  cycle0 = avr->cycle;
}

static void pace(void) {
  if (speed <= 0) return;
  double sim = (double)(avr->cycle - cycle0) / F_CPU_HZ;
  double ahead = sim / speed - wall_s();
  if (ahead > 0.0005) {
    struct timespec d = {0, (long)(ahead * 1e9)};
    nanosleep(&d, NULL);
  } else {
    sched_yield(); /* behind: under SCHED_FIFO, let the other work of this CPU run */
    if (ahead < -0.2) pace_reset(); /* fell behind (slow host): no catch-up burst */
  }
}

typedef enum { WAIT_NONE, WAIT_RUN, WAIT_MEASURE } wait_kind_t;
static wait_kind_t wait_kind;
static avr_cycle_count_t wait_until;

static void handle(char *line) {
  char cmd[16] = {0};
  if (sscanf(line, "%15s", cmd) != 1) return;
  if (!strcmp(cmd, "go")) {
    held = 0;
    pace_reset();
    fprintf(ctl, "ok\n");
  } else if (!strcmp(cmd, "time")) {
    fprintf(ctl, "ok %llu %.3f\n", (unsigned long long)avr->cycle, avr->cycle * 1e6 / F_CPU_HZ);
  } else if (!strcmp(cmd, "run")) {
    double us;
    if (sscanf(line, "%*s %lf", &us) != 1 || us < 0) { fprintf(ctl, "err usage: run US\n"); return; }
    wait_kind = WAIT_RUN;
    wait_until = avr->cycle + (avr_cycle_count_t)(us * F_CPU_HZ / 1e6);
    return; /* replied later */
  } else if (!strcmp(cmd, "measure")) {
    double us;
    if (sscanf(line, "%*s %lf", &us) != 1 || us <= 0) { fprintf(ctl, "err usage: measure US\n"); return; }
    avr_cycle_count_t now = avr->cycle;
    for (int i = 0; i < 2; i++) { pwm[i].high = 0; pwm[i].rises = 0; pwm[i].last_change = now; }
    win_start = now;
    wait_kind = WAIT_MEASURE;
    wait_until = now + (avr_cycle_count_t)(us * F_CPU_HZ / 1e6);
    return;
  } else if (!strcmp(cmd, "enc") || !strcmp(cmd, "encspan")) {
    int ch;
    long long n;
    double us, min_us = 0;
    int span = !strcmp(cmd, "encspan");
    int got = sscanf(line, "%*s %d %lld %lf %lf", &ch, &n, &us, &min_us);
    if (got < (span ? 4 : 3) || ch < 0 || ch > 1 || us <= 0) {
      fprintf(ctl, "err usage: enc CH N PERIOD_US | encspan CH N SPAN_US MIN_US\n");
      return;
    }
    enc_t *e = &enc[ch];
    e->pending += n;
    if (span) {
      long long left = e->pending < 0 ? -e->pending : e->pending;
      double period = left ? us / (double)left : us;
      e->period = (period < min_us ? min_us : period) * F_CPU_HZ / 1e6;
    } else {
      e->period = us * F_CPU_HZ / 1e6;
    }
    if (!e->active && e->pending != 0) {
      e->active = 1;
      e->carry = 0;
      avr_cycle_timer_register(avr, enc_next_delay(e), enc_tick, e);
    }
    fprintf(ctl, "ok\n");
  } else if (!strcmp(cmd, "encq")) {
    fprintf(ctl, "ok %lld %lld %lld %lld\n", enc[0].pending, enc[1].pending, enc[0].emitted, enc[1].emitted);
  } else if (!strcmp(cmd, "pwm")) {
    pwm_report();
  } else if (!strcmp(cmd, "rx")) {
    fprintf(ctl, "ok %llu %llu %llu\n", (unsigned long long)rx_delim_cycle, rx_bytes, rx_taken);
  } else if (!strcmp(cmd, "en")) {
    fprintf(ctl, "ok %llu %llu %llu %llu\n", (unsigned long long)en_fall[0], (unsigned long long)en_rise[0],
            (unsigned long long)en_fall[1], (unsigned long long)en_rise[1]);
  } else if (!strcmp(cmd, "out")) {
    fprintf(ctl, "ok %llu\n", (unsigned long long)out_cycle);
  } else if (!strcmp(cmd, "uart1")) {
    fprintf(ctl, "ok ");
    for (size_t i = 0; i < u1_len; i++) fprintf(ctl, "%02x", u1_buf[i]);
    fprintf(ctl, u1_len ? " %llu\n" : "- %llu\n", u1_dropped);
    u1_len = 0;
  } else if (!strcmp(cmd, "peek")) {
    unsigned addr;
    if (sscanf(line, "%*s %i", (int *)&addr) != 1 || addr > avr->ramend) { fprintf(ctl, "err usage: peek ADDR\n"); return; }
    fprintf(ctl, "ok %u\n", avr->data[addr]);
  } else if (!strcmp(cmd, "pin")) {
    char port;
    int bit, level;
    if (sscanf(line, "%*s %c %d %d", &port, &bit, &level) != 3 || bit < 0 || bit > 7) {
      fprintf(ctl, "err usage: pin PORT BIT LEVEL\n");
      return;
    }
    set_pin(port, bit, level);
    fprintf(ctl, "ok %llu\n", (unsigned long long)avr->cycle);
  } else if (!strcmp(cmd, "press")) {
    double us;
    if (sscanf(line, "%*s %lf", &us) != 1 || us <= 0) { fprintf(ctl, "err usage: press US\n"); return; }
    set_pin(CLMR_PORT_BRIDGE, CLMR_BIT_RESET_BUTTON, 0);
    avr_cycle_timer_register(avr, (avr_cycle_count_t)(us * F_CPU_HZ / 1e6), button_release, NULL);
    fprintf(ctl, "ok %llu\n", (unsigned long long)avr->cycle);
  } else if (!strcmp(cmd, "reset")) {
    avr_reset(avr);
    resets++;
    after_reset();
    fprintf(ctl, "ok %llu\n", (unsigned long long)avr->cycle);
  } else if (!strcmp(cmd, "flood")) {
    double bps, us = 0;
    if (sscanf(line, "%*s %lf %lf", &bps, &us) < 1 || bps < 0) { fprintf(ctl, "err usage: flood BPS [US]\n"); return; }
    flood_start(bps, us);
    fprintf(ctl, "ok\n");
  } else if (!strcmp(cmd, "floodq")) {
    fprintf(ctl, "ok %llu %llu %llu %u\n", flood_offered, flood_taken, host_bridged, br_len());
  } else if (!strcmp(cmd, "adc")) {
    int ch, mv;
    if (sscanf(line, "%*s %d %d", &ch, &mv) != 2 || ch < 0 || ch > 15) { fprintf(ctl, "err usage: adc CH MV\n"); return; }
    avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + ch), (uint32_t)mv);
    fprintf(ctl, "ok\n");
  } else if (!strcmp(cmd, "prof")) {
    unsigned addr;
    if (sscanf(line, "%*s %i", (int *)&addr) != 1) { fprintf(ctl, "err usage: prof ADDR\n"); return; }
    prof_addr = addr;
    prof_on = 1;
    prof_in = 0;
    prof_n = 0;
    fprintf(ctl, "ok\n");
  } else if (!strcmp(cmd, "profq")) {
    if (!prof_n) { fprintf(ctl, "ok 0 0 0 0 0\n"); return; }
    uint32_t *s = malloc(prof_n * sizeof *s);
    unsigned long long sum = 0;
    memcpy(s, prof_samples, prof_n * sizeof *s);
    qsort(s, prof_n, sizeof *s, cmp_u32);
    for (size_t i = 0; i < prof_n; i++) sum += s[i];
    fprintf(ctl, "ok %zu %u %u %u %llu\n", prof_n, s[0], s[prof_n / 2], s[prof_n - 1], sum);
    free(s);
  } else if (!strcmp(cmd, "imu")) {
    char what[16];
    int a = 0, b = 0, c = 0;
    const int got = sscanf(line, "%*s %15s %d %d %d", what, &a, &b, &c);
    if (got == 4 && !strcmp(what, "set")) {
      imu_put16(CLMR_IMU_GYRO_ZOUT_H, a);
      imu_put16(CLMR_IMU_ACCEL_XOUT_H, b);
      imu_put16(CLMR_IMU_ACCEL_YOUT_H, c);
    } else if (got == 2 && !strcmp(what, "nack")) {
      imu.nack = a;
    } else if (got == 2 && !strcmp(what, "stuck")) {
      imu.stuck = a;
    } else {
      fprintf(ctl, "err usage: imu set GZ AX AY | imu nack 0|1 | imu stuck 0|1\n");
      return;
    }
    fprintf(ctl, "ok\n");
  } else if (!strcmp(cmd, "imuq")) {
    fprintf(ctl, "ok %u %u %u %u %u %u\n", imu.bursts, imu.regs[CLMR_IMU_PWR_MGMT_1], imu.regs[CLMR_IMU_SMPLRT_DIV],
            imu.regs[CLMR_IMU_CONFIG], imu.regs[CLMR_IMU_GYRO_CONFIG], imu.regs[CLMR_IMU_ACCEL_CONFIG]);
  } else if (!strcmp(cmd, "resets")) {
    fprintf(ctl, "ok %u\n", resets);
  } else if (!strcmp(cmd, "quit")) {
    fprintf(ctl, "ok\n");
    fflush(ctl);
    _exit(0);
  } else {
    fprintf(ctl, "err unknown command %s\n", cmd);
  }
}

static char linebuf[512];
static size_t linelen;

/* Read whatever stdin has (blocking up to timeout_ms); handle complete lines. 0 on EOF. */
static int poll_control(int timeout_ms) {
  struct pollfd p = {0, POLLIN, 0};
  int r = poll(&p, 1, timeout_ms);
  if (r <= 0) return 1;
  char buf[256];
  ssize_t n = read(0, buf, sizeof buf);
  if (n == 0) return 0;
  if (n < 0) return errno == EINTR || errno == EAGAIN;
  for (ssize_t i = 0; i < n; i++) {
    if (buf[i] == '\n') {
      linebuf[linelen] = 0;
      handle(linebuf);
      fflush(ctl);
      linelen = 0;
    } else if (linelen < sizeof linebuf - 1) {
      linebuf[linelen++] = buf[i];
    }
  }
  return 1;
}

static void skip_sleep(struct avr_t *a, avr_cycle_count_t how_long) {
  (void)a;
  (void)how_long;
}

static void no_poll_sleep(char uart, int keep_stdio) {
  uint32_t f = 0;
  avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS(uart), &f);
  f &= ~AVR_UART_FLAG_POLL_SLEEP;
  if (!keep_stdio) f &= ~AVR_UART_FLAG_STDIO;
  avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS(uart), &f);
}

/* After any reset (the watchdog's, or "reset"): avr_reset() zeroed the PIN registers and dropped
 * every cycle timer; the outside world is still there. */
static void after_reset(void) {
  no_poll_sleep('0', 0);
  no_poll_sleep('1', 0);
  for (int i = 0; i < 12; i++)
    for (int bit = 0; bit < 8; bit++)
      if (driven_mask[i] & (1u << bit)) {
        /* the pin IRQ kept its old value (a raise of the same value is filtered): toggle it so that the
         * zeroed PIN register takes the driven level (no pin interrupt is enabled right after reset) */
        avr_irq_t *irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('A' + i), bit);
        const int level = (driven_level[i] >> bit) & 1;
        avr_raise_irq(irq, !level);
        avr_raise_irq(irq, level);
      }
  for (int i = 0; i < 2; i++) {
    enc[i].pending = 0;
    enc[i].active = 0;
  }
  br_tail = br_head; /* the chip loses nothing on a reset of the MCU, but the bytes went to a dead UART */
  br_host = br_garbage = 0;
  if (flood_bps > 0) avr_cycle_timer_register(avr, 1, flood_tick, NULL);
  pty.xon = 1;
  avr_cycle_timer_register(avr, avr_hz_to_cycles(avr, 1000), uart_pty_flush_timer, &pty);
}

int main(int argc, char **argv) {
  const char *elf = NULL;
  int battery_mv = 12000, steer_mv = 2500, uart1_pty = 0;
  for (int i = 1; i < argc; i++) {
    if (!strcmp(argv[i], "--speed") && i + 1 < argc) speed = atof(argv[++i]);
    else if (!strcmp(argv[i], "--battery-mv") && i + 1 < argc) battery_mv = atoi(argv[++i]);
    else if (!strcmp(argv[i], "--steer-mv") && i + 1 < argc) steer_mv = atoi(argv[++i]);
    else if (!strcmp(argv[i], "--uart1-pty")) uart1_pty = 1;
    else if (!strcmp(argv[i], "--bridge-bytes") && i + 1 < argc) bridge_bytes = (unsigned)atoi(argv[++i]);
    else if (argv[i][0] != '-' && !elf) elf = argv[i];
    else {
      fprintf(stderr, "usage: %s FIRMWARE.elf [--speed X] [--battery-mv MV] [--steer-mv MV] [--uart1-pty] "
              "[--bridge-bytes N]\n", argv[0]);
      return 2;
    }
  }
  if (bridge_bytes < 1 || bridge_bytes > BRIDGE_RING / 2) {
    fprintf(stderr, "pil_harness: --bridge-bytes must be 1..%d\n", BRIDGE_RING / 2);
    return 2;
  }
  if (!elf) {
    fprintf(stderr, "usage: %s FIRMWARE.elf [--speed X] [--battery-mv MV] [--steer-mv MV] [--uart1-pty]\n", argv[0]);
    return 2;
  }
  /* replies go to the real stdout; anything the libraries print goes to stderr */
  int ctl_fd = dup(1);
  dup2(2, 1);
  ctl = fdopen(ctl_fd, "w");
  signal(SIGPIPE, SIG_IGN);
  prctl(PR_SET_PDEATHSIG, SIGKILL); /* never outlive the client (a SCHED_FIFO orphan would spin) */

  elf_firmware_t fw;
  memset(&fw, 0, sizeof fw);
  if (elf_read_firmware(elf, &fw) != 0) {
    fprintf(stderr, "pil_harness: cannot read %s\n", elf);
    return 1;
  }
  strcpy(fw.mmcu, "atmega2560");
  fw.frequency = F_CPU_HZ;
  avr = avr_make_mcu_by_name(fw.mmcu);
  if (!avr) return 1;
  avr_init(avr);
  avr_load_firmware(avr, &fw);
  avr->avcc = avr->vcc = avr->aref = CLMR_ADC_REF_MV;
  avr->log = LOG_WARNING;

  /* Idle sleep: simavr's default sleep callback usleep()s the slept time; the harness paces
   * itself (pace()), so a sleeping MCU just skips ahead to its next event. */
  avr->sleep = skip_sleep;

  uart_pty_init(avr, &pty);
  uart_pty_connect(&pty, '0');
  /* the host's bytes go through the bridge, not straight into UART0 */
  for (avr_io_t *port = avr->io_port; port; port = port->next)
    if (!strcmp(port->kind, "uart") && ((avr_uart_t *)port)->name == '0') uart0 = (avr_uart_t *)port;
  if (!uart0) {
    fprintf(stderr, "pil_harness: no UART0\n");
    return 1;
  }
  avr_unconnect_irq(pty.irq + IRQ_UART_PTY_BYTE_OUT, uart0->io.irq + UART_IRQ_INPUT);
  avr_irq_register_notify(pty.irq + IRQ_UART_PTY_BYTE_OUT, bridge_host_byte, NULL);
  avr_irq_register_notify(uart0->io.irq + UART_IRQ_OUT_XON, bridge_uart_xon, NULL);
  if (uart1_pty) {
    uart_pty_init(avr, &pty1);
    uart_pty_connect(&pty1, '1');
  }
  no_poll_sleep('0', 0);
  no_poll_sleep('1', 0);

  /* idle inputs: encoders at state 11 (pull-ups), e-stop loop closed (low), ADC inputs */
  for (int i = 0; i < 2; i++) enc_apply(&enc[i]);
  set_pin(CLMR_PORT_BRIDGE, CLMR_BIT_ESTOP, 0);
  set_pin(CLMR_PORT_BRIDGE, CLMR_BIT_RESET_BUTTON, 1); /* released (the pull-up) */
  avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + CLMR_ADC_BATTERY),
                (uint32_t)(battery_mv * 10 / CLMR_BATTERY_DIVIDER_X10));
  avr_raise_irq(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + CLMR_ADC_STEER_POT), (uint32_t)steer_mv);

  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(CLMR_PORT_PWM), CLMR_BIT_DRIVE_PWM),
                          pwm_edge, &pwm[0]);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(CLMR_PORT_PWM), CLMR_BIT_STEER_PWM),
                          pwm_edge, &pwm[1]);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT), uart0_in, NULL);
  avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('1'), UART_IRQ_OUTPUT), uart1_out, NULL);
  /* libsimavr allows only 4 shared (watched) IO registers in all, the timer's own included */
  avr_register_io_write(avr, REG_OCR4AL, out_write, NULL);
  avr_register_io_write(avr, REG_PORTA, port_write, (void *)(intptr_t)'A');
  avr_register_io_write(avr, REG_PORTB, port_write, (void *)(intptr_t)'B');
  imu_init();

  fprintf(ctl, "uart %s\n", pty.pty.slavename);
  if (uart1_pty) fprintf(ctl, "uart1 %s\n", pty1.pty.slavename);
  fflush(ctl);

  pace_reset();
  avr_cycle_count_t next_poll = 0, next_pace = 0;
  const avr_cycle_count_t poll_every = F_CPU_HZ / 20000; /* control channel every 50 us */
  const avr_cycle_count_t pace_every = F_CPU_HZ / 2000;
  for (;;) {
    if (held) {
      if (!poll_control(50)) return 0;
      continue;
    }
    avr_cycle_count_t pc0 = avr->pc;
    int state = avr_run(avr);
    rx_vector_check();
    if (prof_on) prof_step();
    if (avr->pc == 0 && pc0 != 0 && avr->cycle > 1) {
      /* reset vector reached again: a watchdog (or jump-to-0) reset */
      resets++;
      after_reset();
    }
    if (state == cpu_Done || state == cpu_Crashed) {
      fprintf(stderr, "pil_harness: CPU stopped (state %d) at pc 0x%x\n", state, avr->pc);
      fprintf(ctl, "err cpu stopped\n");
      fflush(ctl);
      return 1;
    }
    if (wait_kind != WAIT_NONE && avr->cycle >= wait_until) {
      if (wait_kind == WAIT_RUN) fprintf(ctl, "ok %llu\n", (unsigned long long)avr->cycle);
      else pwm_report();
      fflush(ctl);
      wait_kind = WAIT_NONE;
    }
    if (avr->cycle >= next_poll) {
      next_poll = avr->cycle + poll_every;
      if (wait_kind == WAIT_NONE && !poll_control(0)) return 0;
    }
    if (avr->cycle >= next_pace) {
      next_pace = avr->cycle + pace_every;
      pace();
    }
  }
}
