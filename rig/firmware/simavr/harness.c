/* simavr harness for the metronome firmware.
 *
 * Runs an ATmega328P at 16 MHz from an ELF file, paced to the wall clock (simavr alone runs
 * several times faster than the chip), exposes UART0 as a pseudo-terminal, and records every
 * edge of the LED (PB1), trigger (PB2) and click (PD4) pins with its cycle count and the host
 * CLOCK_MONOTONIC ns at which it happened.
 *
 *   simavr-harness [--log FILE] [--no-pace] [--speed X] [--ppm X] [--rt] [--link PATH] firmware.elf
 *
 * stdout gets "PTY <slave path>" once the pty is up (simavr prints its own chatter there too).
 *
 * UART0 <-> pty: the harness bridges the pty itself, in the simulation thread, instead of
 * simavr's uart_pty part: uart_pty 1.6 deadlocks after a burst of more than ~512 bytes (its
 * thread stops polling the pty once its fifo is full and never drains its buffer), it waits
 * for an XON that simavr only sends to firmware that polls UCSR0A (this one is interrupt
 * driven), and it feeds the chip from another thread. Here bytes from the host are moved into
 * UART0's receive fifo (64 bytes) every pace tick while it has room, and every byte the chip
 * sends is written to the pty once its cycle is due.
 * The log (line-buffered text) is:
 *
 *   # simavr-harness 1 freq=<Hz> ppm=<X> paced=<0|1> speed=<X> start_ns=<host ns at cycle 0>
 *   T1OVF <cycle> <host_ns>              first Timer1 overflow: anchors the device counter
 *   E <LED|TRIGGER|CLICK> <0|1> <cycle> <host_ns>
 *   STATS good=.. bad_checksum=.. ...    the firmware's own line counters (read from its RAM
 *                                        by ELF symbol) on a clean stop, then
 *   END <cycle> <host_ns> lost=<n>       n = chip bytes the pty refused
 *
 * Pacing: cycle c is due at start_ns + c / (freq * (1 + ppm/1e6) * speed) s. A cycle timer every
 * PACE_CYCLES (100 us of device time) sleeps until its cycle is due, which also caps how far
 * simavr jumps while the chip sleeps, so the chip is never more than 100 us ahead of the wall
 * clock when a byte arrives from the host; before a pin edge or a UART byte leaves the chip
 * the harness waits until it is due, so what the host sees never runs ahead of the device
 * clock. simavr's own sleep pacing (usleep while the chip sleeps) is replaced by this.
 * --ppm makes the simulated crystal fast (positive) or slow against the host clock.
 */
#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <sched.h>
#include <inttypes.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_cycle_timers.h"
#include "sim_elf.h"
#include "sim_interrupts.h"
#include <pty.h>

#define MCU "atmega328p"
#define FREQ 16000000UL
#define PACE_CYCLES 1600 /* 100 us of device time between wall-clock checks */
#define TIMER1_COMPA_VECTOR 11
#define TIMER1_COMPB_VECTOR 12
#define TIMER1_OVF_VECTOR 13
#define TCCR1A_ADDR 0x80 /* data-space address on the ATmega328P */
#define DDRB_ADDR 0x24

typedef struct {
    const char *name;
    char port;
    int bit;
    int level;
    int com_shift; /* Timer1 output-compare pin: position of its COM1x bits in TCCR1A; else -1 */
} pin_t;

static pin_t pins[] = {
    {"LED", 'B', 1, 0, 6},     /* OC1A, COM1A1:0 = TCCR1A bits 7:6 */
    {"TRIGGER", 'B', 2, 0, 4}, /* OC1B, COM1B1:0 = TCCR1A bits 5:4 */
    {"CLICK", 'D', 4, 0, -1},
};

DEFINE_FIFO(uint16_t, uart_fifo); /* the accessors of avr_uart_t's receive fifo */

static avr_t *avr;
static avr_uart_t *uart0;
static avr_irq_t *uart0_in;
static int pty_master = -1;
static uint8_t host_buf[256]; /* bytes read from the pty, not yet in the chip's fifo */
static size_t host_len, host_done;
static uint64_t bytes_lost;   /* chip -> host bytes the pty could not take (host not reading) */
static FILE *log_file;
static int pace = 1;
static double ns_per_cycle;
static int64_t start_ns;
static int t1ovf_seen;
static volatile sig_atomic_t stop_requested;

static int64_t mono_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

/* Sleep until the wall-clock instant that `cycle` corresponds to (no-op when behind). */
static void wait_due(avr_cycle_count_t cycle)
{
    if (!pace)
        return;
    int64_t due = start_ns + (int64_t)((double)cycle * ns_per_cycle);
    if (due <= mono_ns())
        return;
    struct timespec ts = {.tv_sec = due / 1000000000LL, .tv_nsec = due % 1000000000LL};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR && !stop_requested)
        ;
}

static void log_level(pin_t *p, int level)
{
    if (level == p->level)
        return;
    p->level = level;
    wait_due(avr->cycle);
    fprintf(log_file, "E %s %d %" PRIu64 " %" PRId64 "\n", p->name, level, (uint64_t)avr->cycle,
            mono_ns());
}

/* A port pin driven by software. */
static void pin_changed(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    log_level(param, (value & 0xFF) != 0);
}

/* An output-compare pin, derived from Timer1's compare matches and the COM bits as the
 * datasheet specifies for normal mode. simavr 1.6 also applies fast-PWM semantics ("set on
 * match" pins are cleared at every overflow, and whenever OCR1x is written) to these pins in
 * normal mode, which would put phantom edges on the LED and trigger for beats near a Timer1
 * overflow, so the timer's own pin output is not used. The compare vector's "pending" IRQ is
 * raised at the match cycle, whether or not the interrupt is enabled. */
static void compare_match(struct avr_irq_t *irq, uint32_t value, void *param)
{
    pin_t *p = param;
    if (!value)
        return;
    irq->value = 0; /* re-arm: an unserviced (disabled) vector would otherwise filter repeats */
    if (!(avr->data[DDRB_ADDR] & (1 << p->bit)))
        return;
    switch ((avr->data[TCCR1A_ADDR] >> p->com_shift) & 3) {
    case 1: log_level(p, !p->level); break; /* toggle */
    case 2: log_level(p, 0); break;         /* clear */
    case 3: log_level(p, 1); break;         /* set */
    default: break;                         /* disconnected: the port bit (0) drives it */
    }
}

static void timer1_overflow(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (!value || t1ovf_seen)
        return;
    t1ovf_seen = 1;
    fprintf(log_file, "T1OVF %" PRIu64 " %" PRId64 "\n", (uint64_t)avr->cycle, mono_ns());
}

static void uart_byte_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    uint8_t b = (uint8_t)value;
    wait_due(avr->cycle); /* the byte reaches the pty no earlier than the chip sent it */
    if (write(pty_master, &b, 1) != 1)
        bytes_lost++;
}

/* Host -> chip: top up UART0's receive fifo from the pty (non-blocking). avr_uart then
 * delivers the bytes to the firmware at the baud rate. */
static void feed_uart(void)
{
    while (!uart_fifo_isfull(&uart0->input)) {
        if (host_done == host_len) {
            ssize_t r = read(pty_master, host_buf, sizeof(host_buf));
            if (r <= 0)
                return;
            host_len = (size_t)r;
            host_done = 0;
        }
        avr_raise_irq(uart0_in, host_buf[host_done++]);
    }
}

/* simavr 1.6 times a UART byte as start + data + parity + stop bits even without parity
 * (11 bits for 8N1); the firmware runs 8N1, so byte times are made 10 bits long, as on the
 * chip. Reapplied whenever the firmware reprograms the baud rate. */
static void fix_uart_byte_time(void)
{
    static avr_cycle_count_t fixed;
    if (uart0->cycles_per_byte && uart0->cycles_per_byte != fixed) {
        fixed = uart0->cycles_per_byte * 10 / 11;
        uart0->cycles_per_byte = fixed;
    }
}

/* Every PACE_CYCLES: pace, then pass on what the host wrote. */
static avr_cycle_count_t pace_tick(struct avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)a;
    (void)param;
    wait_due(when);
    fix_uart_byte_time();
    feed_uart();
    return when + PACE_CYCLES;
}

/* Replaces simavr's sleep callback (which usleeps on its own): pace_tick does the pacing. */
static void no_sleep(struct avr_t *a, avr_cycle_count_t how_long)
{
    (void)a;
    (void)how_long;
}

/* Little-endian 16-bit words of a firmware variable, found by its ELF symbol; 0 if absent. */
static int read_u16s(const elf_firmware_t *fw, const char *name, uint16_t *out, int n)
{
#if ELF_SYMBOLS
    for (uint32_t i = 0; i < fw->symbolcount; i++) {
        const avr_symbol_t *sym = fw->symbol[i];
        if (strcmp(sym->symbol, name) != 0 || sym->addr < 0x800000)
            continue;
        uint32_t a = sym->addr - 0x800000; /* data space, as avr->data indexes it */
        if (a + 2u * (uint32_t)n > (uint32_t)avr->ramend + 1)
            return 0;
        for (int k = 0; k < n; k++)
            out[k] = avr->data[a + 2 * k] | (avr->data[a + 2 * k + 1] << 8);
        return 1;
    }
#endif
    (void)fw;
    (void)name;
    (void)out;
    (void)n;
    return 0;
}

/* The firmware's own counters (protocol.h protocol_stats_t, uart.h, beats.h) at exit. */
static void log_device_stats(const elf_firmware_t *fw)
{
    uint16_t st[7], overruns, missed;
    if (!read_u16s(fw, "protocol_stats", st, 7) || !read_u16s(fw, "uart_rx_overruns", &overruns, 1) ||
        !read_u16s(fw, "beats_missed", &missed, 1))
        return;
    fprintf(log_file,
            "STATS good=%u bad_checksum=%u missing_checksum=%u too_long=%u not_ascii=%u empty=%u"
            " weak_checksum=%u rx_overruns=%u beats_missed=%u\n",
            st[0], st[1], st[2], st[3], st[4], st[5], st[6], overruns, missed);
}

static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

static void usage(const char *argv0)
{
    fprintf(stderr,
            "usage: %s [--log FILE] [--no-pace] [--speed X] [--ppm X] [--rt] [--link PATH]"
            " firmware.elf\n"
            "  --log FILE   pin-edge log (default: stderr)\n"
            "  --no-pace    run as fast as simavr can (device-time checks only)\n"
            "  --speed X    pace to X times real time (default 1)\n"
            "  --ppm X      device clock error against the host, parts per million\n"
            "  --rt         SCHED_FIFO priority when paced (needs CAP_SYS_NICE)\n"
            "  --link PATH  symlink to the pty slave\n",
            argv0);
}

int main(int argc, char **argv)
{
    const char *log_path = NULL, *link_path = NULL;
    double ppm = 0.0, speed = 1.0;
    int rt = 0;
    static const struct option opts[] = {
        {"log", required_argument, 0, 'l'}, {"no-pace", no_argument, 0, 'n'},
        {"ppm", required_argument, 0, 'p'}, {"link", required_argument, 0, 'k'},
        {"speed", required_argument, 0, 's'}, {"rt", no_argument, 0, 'r'},
        {"help", no_argument, 0, 'h'},      {0, 0, 0, 0},
    };
    int c;
    while ((c = getopt_long(argc, argv, "", opts, NULL)) != -1) {
        switch (c) {
        case 'l': log_path = optarg; break;
        case 'n': pace = 0; break;
        case 'p': ppm = strtod(optarg, NULL); break;
        case 'k': link_path = optarg; break;
        case 's': speed = strtod(optarg, NULL); break;
        case 'r': rt = 1; break;
        case 'h': usage(argv[0]); return 0;
        default: usage(argv[0]); return 2;
        }
    }
    if (optind != argc - 1) {
        usage(argv[0]);
        return 2;
    }
    const char *elf_path = argv[optind];

    log_file = log_path ? fopen(log_path, "w") : stderr;
    if (!log_file) {
        fprintf(stderr, "harness: cannot write %s: %s\n", log_path, strerror(errno));
        return 1;
    }
    setvbuf(log_file, NULL, _IOLBF, 0);

    elf_firmware_t fw;
    memset(&fw, 0, sizeof(fw));
    if (access(elf_path, R_OK) != 0 || elf_read_firmware(elf_path, &fw) != 0) {
        fprintf(stderr, "harness: cannot read firmware %s\n", elf_path);
        return 1;
    }
    avr = avr_make_mcu_by_name(MCU);
    if (!avr) {
        fprintf(stderr, "harness: simavr has no %s core\n", MCU);
        return 1;
    }
    avr_init(avr);
    fw.frequency = FREQ;
    avr_load_firmware(avr, &fw);
    avr->frequency = FREQ;

    if (speed <= 0) {
        fprintf(stderr, "harness: --speed must be positive\n");
        return 2;
    }
    /* Real-time priority so a busy host does not delay the wake-ups by milliseconds; only
     * when paced (an unpaced simulation spins and must not starve the machine). */
    if (rt && pace) {
        struct sched_param sp = {.sched_priority = 10};
        if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0)
            fprintf(stderr, "harness: no real-time priority (%s); timing may jitter\n",
                    strerror(errno));
    }

    for (avr_io_t *io = avr->io_port; io; io = io->next)
        if (io->kind && strcmp(io->kind, "uart") == 0 && ((avr_uart_t *)io)->name == '0')
            uart0 = (avr_uart_t *)io;
    uart0_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    if (!uart0 || !uart0_in) {
        fprintf(stderr, "harness: simavr's %s has no UART0\n", MCU);
        return 1;
    }
    uint32_t flags = 0; /* no stdio echo of the chip's output */
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~AVR_UART_FLAG_STDIO;
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);

    /* The pty. The harness keeps the slave open too: with no slave open the master reads
     * EIO, and raw mode keeps the line discipline from echoing the chip's output back to it
     * before the host has configured the port. */
    int slave;
    char slave_name[256];
    if (openpty(&pty_master, &slave, slave_name, NULL, NULL) != 0) {
        fprintf(stderr, "harness: no pseudo-terminal: %s\n", strerror(errno));
        return 1;
    }
    struct termios tio;
    tcgetattr(slave, &tio);
    cfmakeraw(&tio);
    tcsetattr(slave, TCSANOW, &tio);
    tcgetattr(pty_master, &tio);
    cfmakeraw(&tio);
    tcsetattr(pty_master, TCSANOW, &tio);
    fcntl(pty_master, F_SETFL, fcntl(pty_master, F_GETFL) | O_NONBLOCK);
    if (link_path) {
        unlink(link_path);
        if (symlink(slave_name, link_path) != 0)
            fprintf(stderr, "harness: cannot link %s: %s\n", link_path, strerror(errno));
    }

    for (size_t i = 0; i < sizeof(pins) / sizeof(pins[0]); i++) {
        if (pins[i].com_shift < 0) {
            avr_irq_t *irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(pins[i].port), pins[i].bit);
            avr_irq_register_notify(irq, pin_changed, &pins[i]);
        } else {
            int vector = pins[i].com_shift == 6 ? TIMER1_COMPA_VECTOR : TIMER1_COMPB_VECTOR;
            avr_irq_t *irq = avr_get_interrupt_irq(avr, vector);
            if (!irq) {
                fprintf(stderr, "harness: no Timer1 compare vector %d\n", vector);
                return 1;
            }
            avr_irq_register_notify(irq + AVR_INT_IRQ_PENDING, compare_match, &pins[i]);
        }
    }
    avr_irq_t *ovf = avr_get_interrupt_irq(avr, TIMER1_OVF_VECTOR);
    if (ovf)
        avr_irq_register_notify(ovf + AVR_INT_IRQ_PENDING, timer1_overflow, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_byte_out, NULL);

    struct sigaction sa;
    memset(&sa, 0, sizeof(sa));
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    prctl(PR_SET_TIMERSLACK, 1UL); /* wake-ups to the microsecond, not the default 50 us */

    ns_per_cycle = 1e9 / ((double)FREQ * (1.0 + ppm * 1e-6) * speed);
    start_ns = mono_ns();
    fprintf(log_file,
            "# simavr-harness 1 freq=%lu ppm=%.3f paced=%d speed=%.6g start_ns=%" PRId64 "\n",
            FREQ, ppm, pace, speed, start_ns);
    printf("PTY %s\n", slave_name);
    fflush(stdout);

    avr->sleep = no_sleep;
    avr_cycle_timer_register(avr, PACE_CYCLES, pace_tick, NULL);
    int state = cpu_Running;
    while (!stop_requested) {
        state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed)
            break;
    }
    if (link_path)
        unlink(link_path);
    log_device_stats(&fw);
    fprintf(log_file, "END %" PRIu64 " %" PRId64 " lost=%" PRIu64 "\n", (uint64_t)avr->cycle,
            mono_ns(), bytes_lost);
    fflush(log_file);
    if (state == cpu_Crashed) {
        fprintf(stderr, "harness: the firmware crashed at cycle %" PRIu64 "\n", (uint64_t)avr->cycle);
        return 1;
    }
    return 0;
}
