#include <avr/interrupt.h>
#include <avr/io.h>

#include "click.h"
#include "pins.h"

static volatile uint8_t edges_left;

void click_init(void)
{
    CLICK_PORT &= ~_BV(CLICK_BIT);
    CLICK_DDR |= _BV(CLICK_BIT);
    TCCR2A = _BV(WGM21); /* CTC, TOP = OCR2A */
    TCCR2B = 0;          /* stopped until a beat */
    OCR2A = 31;          /* 32 ticks of 4 us = one half period of 128 us */
    TIMSK2 = _BV(OCIE2A);
}

void click_start_isr(void)
{
    CLICK_PORT |= _BV(CLICK_BIT); /* first edge now, within a few us of the beat */
    edges_left = CLICK_EDGES - 1;
    TCNT2 = 0;
    TIFR2 = _BV(OCF2A);
    TCCR2B = _BV(CS22); /* clk/64 */
}

ISR(TIMER2_COMPA_vect)
{
    if (edges_left) {
        CLICK_PORT ^= _BV(CLICK_BIT);
        edges_left--;
    } else {
        CLICK_PORT &= ~_BV(CLICK_BIT);
        TCCR2B = 0;
    }
}
