/* Processor-in-the-loop harness: the real firmware ELF on a simulated ATmega2560 (libsimavr).
 *
 *   pil_harness FIRMWARE.elf [--speed X] [--battery-mv MV] [--steer-mv MV] [--uart1-pty]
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
 *   adc CH MV               set an ADC input voltage
 *   prof ADDR               profile calls to the code at byte address ADDR (a symbol)
 *   profq                   ok <calls> <min> <median> <max> <sum> (cycles from entry to return)
 *   resets                  ok <number of MCU resets seen>
 *   quit                    exit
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
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_time.h"
#include "uart_pty.h"

#include "../clmr_firmware/src/pins.h"

#define F_CPU_HZ 16000000UL
/* Mega 2560 data-space addresses of the registers the harness watches */
#define REG_PORTA 0x22 /* DIR, EN outputs and the e-stop input (re-driven after each write) */
#define REG_OCR4AL 0xA8 /* drive PWM compare: the command-to-output latency */

static avr_t *avr;
static uart_pty_t pty, pty1;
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
 * after each write to PORTA (the firmware writes PORTA all the time; PORTD and PORTE, the
 * encoder ports, only in setup). */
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

int main(int argc, char **argv) {
  const char *elf = NULL;
  int battery_mv = 12000, steer_mv = 2500, uart1_pty = 0;
  for (int i = 1; i < argc; i++) {
    if (!strcmp(argv[i], "--speed") && i + 1 < argc) speed = atof(argv[++i]);
    else if (!strcmp(argv[i], "--battery-mv") && i + 1 < argc) battery_mv = atoi(argv[++i]);
    else if (!strcmp(argv[i], "--steer-mv") && i + 1 < argc) steer_mv = atoi(argv[++i]);
    else if (!strcmp(argv[i], "--uart1-pty")) uart1_pty = 1;
    else if (argv[i][0] != '-' && !elf) elf = argv[i];
    else {
      fprintf(stderr, "usage: %s FIRMWARE.elf [--speed X] [--battery-mv MV] [--steer-mv MV] [--uart1-pty]\n",
              argv[0]);
      return 2;
    }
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
  if (uart1_pty) {
    uart_pty_init(avr, &pty1);
    uart_pty_connect(&pty1, '1');
  }
  no_poll_sleep('0', 0);
  no_poll_sleep('1', 0);

  /* idle inputs: encoders at state 11 (pull-ups), e-stop loop closed (low), ADC inputs */
  for (int i = 0; i < 2; i++) enc_apply(&enc[i]);
  set_pin(CLMR_PORT_BRIDGE, CLMR_BIT_ESTOP, 0);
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
      no_poll_sleep('0', 0);
      no_poll_sleep('1', 0);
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
