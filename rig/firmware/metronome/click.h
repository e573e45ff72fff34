/* Click burst on the buzzer pin: a CLICK_HZ square wave for CLICK_US, from Timer2. */
#ifndef METRONOME_CLICK_H
#define METRONOME_CLICK_H

#define CLICK_HZ 3906    /* 16 MHz / 64 / 32 / 2 */
#define CLICK_EDGES 40   /* 20 periods: 40 x 128 us = 5.1 ms */

void click_init(void);
void click_start_isr(void); /* call with interrupts masked (from the beat interrupt) */

#endif
