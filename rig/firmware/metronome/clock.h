/* Free-running device clock: Timer1 at F_CPU/8 (0.5 us ticks), read as 32-bit microseconds.
 *
 * t_us = START_US + overflows * 32768 + TCNT1 / 2   (mod 2^32)
 *
 * so the counter has 1 us resolution, wraps at 2^32 us (~71.6 min) exactly as protocol v1
 * says, and every microsecond value maps to one even Timer1 tick (clock_tick16), which is
 * what lets the beat outputs be driven by the output-compare hardware at the exact tick. */
#ifndef METRONOME_CLOCK_H
#define METRONOME_CLOCK_H

#include <stdint.h>

#ifndef START_US
#define START_US 0UL /* counter value at reset; `make START_US=4294960000` wraps 7 s in */
#endif

void clock_init(void);
/* Current counter, us. Safe from main code (briefly masks interrupts). */
uint32_t clock_us(void);
/* Same, for interrupt handlers (interrupts already masked). */
uint32_t clock_us_isr(void);
/* Low 16 bits of the Timer1 tick at which the counter reads t_us. */
static inline uint16_t clock_tick16(uint32_t t_us) { return (uint16_t)((t_us - START_US) << 1); }

#endif
