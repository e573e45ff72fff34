#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "beats.h"
#include "click.h"
#include "clock.h"
#include "pins.h"
#include "trigger.h"

enum { OUT_IDLE, OUT_WAIT_SET, OUT_WAIT_CLEAR };

#define FLASH_TICKS ((uint16_t)(FLASH_US * 2))
#define COM1A_MASK (_BV(COM1A1) | _BV(COM1A0))

static volatile uint8_t led_state, fired;

/* Schedule: owned by the main loop. */
static uint8_t running;
static uint16_t spm = DEFAULT_SPM;
static uint32_t anchor_us, anchor_n;
static beat_t next;
uint16_t beats_missed;

static uint32_t beat_time(uint32_t n)
{
    /* round(k * 60e6 / spm) = floor((k * 120e6 + spm) / (2 spm)); k * 120e6 fits in 64 bits
     * for any 32-bit k. The sum wraps mod 2^32 like the counter itself. */
    uint64_t k = (uint64_t)(n - anchor_n);
    uint64_t off = (k * 120000000ULL + spm) / (2U * (uint32_t)spm);
    return anchor_us + (uint32_t)off;
}

void beats_init(void)
{
    LED_DDR |= _BV(LED_BIT);
    trigger_init();
    led_state = OUT_IDLE;
    running = 0;
}

static void arm(uint32_t t_us)
{
    uint16_t tick = clock_tick16(t_us);
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        OCR1A = tick;
        if (TIFR1 & _BV(OCF1A)) /* see trigger.c, arm_next_isr */
            TIFR1 = _BV(OCF1A);
        TCCR1A |= COM1A_MASK; /* set OC1A on compare match */
        led_state = OUT_WAIT_SET;
        TIMSK1 |= _BV(OCIE1A);
        trigger_arm_beat_isr(tick); /* the same tick on OC1B, unless a frame train owns it */
    }
}

ISR(TIMER1_COMPA_vect)
{
    if (led_state == OUT_WAIT_SET) { /* the hardware has just raised the LED: the beat */
        click_start_isr();
        TCCR1A = (TCCR1A & ~COM1A_MASK) | _BV(COM1A1); /* clear on the next match */
        OCR1A += FLASH_TICKS;
        led_state = OUT_WAIT_CLEAR;
        fired = 1;
    } else { /* the LED has just gone out */
        TCCR1A &= ~COM1A_MASK;
        TIMSK1 &= ~_BV(OCIE1A);
        led_state = OUT_IDLE;
    }
}

uint8_t beats_busy(void) { return led_state == OUT_WAIT_SET || fired; }
uint8_t beats_running(void) { return running; }
uint32_t beats_next_us(void) { return next.t_us; }
uint8_t beats_fired(void) { return fired; }

static void advance(void)
{
    next.n++;
    next.t_us = beat_time(next.n);
}

uint8_t beats_poll(beat_t *out)
{
    uint8_t got = 0;
    if (fired) {
        fired = 0;
        *out = next;
        got = 1;
        advance();
    }
    if (!running || led_state != OUT_IDLE || !trigger_beat_idle())
        return got;
    int32_t left = (int32_t)(next.t_us - clock_us());
    if (left > ARM_WINDOW_US)
        return got;
    if (left < ARM_MARGIN_US) {
        beats_missed++;
        advance();
        return got;
    }
    arm(next.t_us);
    return got;
}

void beats_set_tempo(uint16_t new_spm)
{
    if (running) { /* the next beat keeps its time; the new tempo counts from it */
        anchor_us = next.t_us;
        anchor_n = next.n;
    }
    spm = new_spm;
}

uint32_t beats_start(void)
{
    anchor_us = clock_us() + START_LEAD_US;
    if (!trigger_beat_mode()) /* genlock: beat 0 is a frame pulse */
        anchor_us = trigger_first_frame_after(anchor_us);
    anchor_n = 0;
    next.n = 0;
    next.t_us = anchor_us;
    running = 1;
    return anchor_us;
}

void beats_stop(void) { running = 0; }
