/* Metronome firmware for an ATmega328P at 16 MHz (Arduino Uno/Nano), protocol v1.
 * See docs/firmware.md for the protocol, pins, timing and how to flash it. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>

#include "beats.h"
#include "click.h"
#include "clock.h"
#include "protocol.h"
#include "uart.h"

/* A 1 ms wake-up tick: the main loop sleeps between interrupts and must look at the beat
 * schedule at least once inside every ARM_WINDOW_US - ARM_MARGIN_US. */
EMPTY_INTERRUPT(TIMER0_COMPA_vect);

static void tick_init(void)
{
    TCCR0A = _BV(WGM01); /* CTC */
    OCR0A = 249;         /* 250 ticks of 4 us */
    TIMSK0 = _BV(OCIE0A);
    TCCR0B = _BV(CS01) | _BV(CS00); /* clk/64 */
}

int main(void)
{
    static line_t line;
    uint8_t have_line = 0;

    clock_init();
    click_init();
    beats_init();
    uart_init();
    tick_init();
    set_sleep_mode(SLEEP_MODE_IDLE); /* timers and UART keep running */
    sei();

    for (;;) {
        beat_t beat;
        if (beats_poll(&beat))
            protocol_send_beat(&beat);
        uint8_t c;
        uint32_t stamp = 0;
        while (!have_line && uart_getc(&c, &stamp))
            have_line = line_feed(&line, c, stamp);
        if (have_line && protocol_handle(&line)) {
            have_line = 0;
            continue; /* more bytes may be waiting */
        }
        /* Sleep until the next interrupt unless there is work; interrupts stay masked
         * between the check and the sleep so a wake-up cannot slip in between. */
        cli();
        uint8_t work = beats_fired() || (have_line ? !beats_busy() : uart_rx_pending());
        if (!work) {
            sleep_enable();
            sei();
            sleep_cpu(); /* the instruction after sei always runs first */
            sleep_disable();
        }
        sei();
    }
}
