#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "beats.h"
#include "clock.h"
#include "pins.h"
#include "trigger.h"

#define COM1B_MASK (_BV(COM1B1) | _BV(COM1B0))
#define COM1B_SET (_BV(COM1B1) | _BV(COM1B0))
#define COM1B_CLEAR _BV(COM1B1)
#define TIMER1_SPAN_US 32768L /* one Timer1 period: a compare value recurs this often */
#define DIRECT_ARM_US 32000L  /* closer than this: load the pulse's own tick at once */
#define WAYPOINT_TICKS 32768U /* farther: look again every 16.384 ms */
#define MIN_LEAD_US 20L       /* closer than this is too late to arm a pulse */

enum { T_IDLE, T_BEAT_SET, T_BEAT_CLEAR, T_FAR, T_SET, T_CLEAR };

/* A frame train: pulse k at anchor + k*q + floor((2*k*r + fps) / (2*fps)) us, r = 1e6 % fps,
 * which is round(k * 1e6 / fps) without a division per pulse. */
typedef struct {
    uint16_t fps;
    uint32_t anchor;
    uint32_t q;        /* 1e6 / fps */
    uint16_t r2;       /* 2 * (1e6 % fps) */
    uint16_t e;        /* (2*k*r + fps) mod 2*fps */
    uint32_t next_us;  /* pulse k (the one armed, high, or next) */
    uint16_t width_ticks;
} train_t;

static volatile uint8_t state;
static train_t train, pending;
static volatile uint8_t pending_set;
uint16_t trigger_frames_missed;

static void train_load(train_t *t, uint16_t fps, uint32_t t_a)
{
    t->fps = fps;
    t->anchor = t_a;
    if (!fps)
        return;
    t->q = 1000000UL / fps;
    t->r2 = (uint16_t)(2 * (1000000UL % fps));
    t->e = fps;
    t->next_us = t_a;
    uint32_t width = t->q / 2 < TRIGGER_US ? t->q / 2 : TRIGGER_US;
    t->width_ticks = (uint16_t)(2 * width);
}

static void train_step(train_t *t)
{
    t->next_us += t->q;
    t->e += t->r2;
    if (t->e >= 2 * t->fps) {
        t->e -= 2 * t->fps;
        t->next_us++;
    }
}

/* Arm the train's next pulse (interrupts masked; the pin is low). `fresh`: not from the
 * compare interrupt itself, so a stale compare flag may be set and is cleared first. */
static void arm_next_isr(uint8_t fresh)
{
    int32_t left = (int32_t)(train.next_us - clock_us_isr());
    while (left < MIN_LEAD_US) { /* late (cannot happen at <= 1000 Hz): skip, count */
        trigger_frames_missed++;
        train_step(&train);
        left = (int32_t)(train.next_us - clock_us_isr());
    }
    TCCR1A &= ~COM1B_MASK;
    if (left < DIRECT_ARM_US) {
        OCR1B = clock_tick16(train.next_us);
        TCCR1A |= COM1B_SET;
        state = T_SET;
    } else {
        OCR1B = clock_tick16(clock_us_isr() + TIMER1_SPAN_US / 2);
        state = T_FAR;
    }
    /* Inside the compare interrupt no stale flag can be set (entering it cleared the flag,
     * and the new match is ahead), so TIFR1 is written only when needed: simavr 1.6 clears
     * every Timer1 flag on any TIFR1 write, and a write while an overflow was pending lost
     * that overflow (the device clock fell 32.768 ms behind). On the chip it is the same. */
    if (fresh && (TIFR1 & _BV(OCF1B)))
        TIFR1 = _BV(OCF1B);
    TIMSK1 |= _BV(OCIE1B);
}

static void apply_isr(const train_t *t, uint8_t fresh)
{
    TCCR1A &= ~COM1B_MASK;
    train = *t;
    if (train.fps) {
        arm_next_isr(fresh);
    } else {
        TIMSK1 &= ~_BV(OCIE1B);
        state = T_IDLE;
    }
}

ISR(TIMER1_COMPB_vect)
{
    switch (state) {
    case T_BEAT_SET: /* the hardware has just raised the pin at the beat */
        TCCR1A = (TCCR1A & ~COM1B_MASK) | COM1B_CLEAR;
        OCR1B += (uint16_t)(TRIGGER_US * 2);
        state = T_BEAT_CLEAR;
        break;
    case T_BEAT_CLEAR:
        TCCR1A &= ~COM1B_MASK;
        TIMSK1 &= ~_BV(OCIE1B);
        state = T_IDLE;
        break;
    case T_FAR: /* a waypoint on the way to a pulse more than one timer period ahead */
        if ((int32_t)(train.next_us - clock_us_isr()) < DIRECT_ARM_US) {
            OCR1B = clock_tick16(train.next_us);
            TCCR1A |= COM1B_SET;
            state = T_SET;
        } else {
            OCR1B += WAYPOINT_TICKS;
        }
        break;
    case T_SET: /* a frame pulse has just risen */
        TCCR1A = (TCCR1A & ~COM1B_MASK) | COM1B_CLEAR;
        OCR1B += train.width_ticks;
        state = T_CLEAR;
        break;
    case T_CLEAR: /* ... and fallen: on to the next one, or to a new train */
        if (pending_set) {
            pending_set = 0;
            apply_isr(&pending, 0);
        } else {
            train_step(&train);
            arm_next_isr(0);
        }
        break;
    default:
        TIMSK1 &= ~_BV(OCIE1B);
        break;
    }
}

void trigger_init(void)
{
    TRIGGER_DDR |= _BV(TRIGGER_BIT);
    state = T_IDLE;
    train.fps = 0;
}

void trigger_arm_beat_isr(uint16_t tick)
{
    if (state != T_IDLE || train.fps || pending_set)
        return;
    OCR1B = tick;
    if (TIFR1 & _BV(OCF1B)) /* see arm_next_isr */
        TIFR1 = _BV(OCF1B);
    TCCR1A |= COM1B_SET;
    state = T_BEAT_SET;
    TIMSK1 |= _BV(OCIE1B);
}

uint8_t trigger_beat_idle(void)
{
    return !(state == T_BEAT_SET || state == T_BEAT_CLEAR);
}

uint8_t trigger_beat_mode(void) { return train.fps == 0 && !pending_set; }

void trigger_set_frames(uint16_t fps, uint32_t t_a)
{
    train_t t;
    train_load(&t, fps, t_a);
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        if (state == T_CLEAR) { /* a pulse is high: let it finish, then switch */
            pending = t;
            pending_set = 1;
        } else {
            apply_isr(&t, 1);
        }
    }
}

uint16_t trigger_fps(void)
{
    uint16_t f;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { f = pending_set ? pending.fps : train.fps; }
    return f;
}

uint32_t trigger_anchor(void)
{
    uint32_t a;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { a = pending_set ? pending.anchor : train.anchor; }
    return a;
}

uint32_t trigger_first_frame_after(uint32_t t_us)
{
    train_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = pending_set ? pending : train; }
    while ((int32_t)(t.next_us - t_us) < 0)
        train_step(&t);
    return t.next_us;
}
