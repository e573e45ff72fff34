#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "clock.h"

static volatile uint32_t overflows; /* Timer1 overflows since reset (32768 us each) */

ISR(TIMER1_OVF_vect) { overflows++; }

void clock_init(void)
{
    TCCR1A = 0; /* normal mode; the beat module drives the COM1A/COM1B bits */
    TCCR1B = 0;
    TCNT1 = 0;
    overflows = 0;
    TIFR1 = _BV(TOV1) | _BV(OCF1A) | _BV(OCF1B);
    TIMSK1 = _BV(TOIE1);
    TCCR1B = _BV(CS11); /* clk/8: 2 MHz, 0.5 us per tick */
}

uint32_t clock_us_isr(void)
{
    uint16_t t = TCNT1;
    uint32_t o = overflows;
    /* An overflow that happened after interrupts were masked is still pending: a small TCNT1
     * read means it happened before the read and belongs to this reading. */
    if ((TIFR1 & _BV(TOV1)) && t < 0x8000)
        o++;
    return START_US + (o << 15) + (t >> 1);
}

uint32_t clock_us(void)
{
    uint32_t v;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { v = clock_us_isr(); }
    return v;
}
