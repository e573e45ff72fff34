/* Beat schedule and beat outputs.
 *
 * Beat n of a run is due at t_n = t0 + round((n - n_a) * 60e6 / spm) us after the anchor
 * (t0, n_a): absolute times, so rounding never accumulates. About ARM_WINDOW_US before a beat
 * the main loop loads its tick into OCR1A/OCR1B with "set on compare match": the LED and
 * trigger pins rise in hardware at exactly that tick, whatever the CPU is doing. The compare
 * interrupts then switch the same channels to "clear on compare match" FLASH_US / TRIGGER_US
 * later and start the click. */
#ifndef METRONOME_BEATS_H
#define METRONOME_BEATS_H

#include <stdint.h>

#define FLASH_US 20000UL      /* LED on time per beat */
#define TRIGGER_US 1000UL     /* trigger pulse width */
#define ARM_WINDOW_US 30000L  /* arm the compare this long before a beat (< one 32.768 ms period) */
#define ARM_MARGIN_US 200L    /* closer than this is too late to arm: the beat is missed */
#define START_LEAD_US 50000UL /* beat 0 comes this long after START is applied */
#define DEFAULT_SPM 60

typedef struct {
    uint32_t n;
    uint32_t t_us;
} beat_t;

void beats_init(void);
/* Service the schedule; returns 1 and fills *out when a beat has fired since the last call. */
uint8_t beats_poll(beat_t *out);
/* 1 while a beat is armed in the compare unit or fired but not yet polled: schedule changes
 * (START, STOP, TEMPO) wait until it is 0, at most ARM_WINDOW_US. While it is 0 no beat can
 * fire before the next beats_poll(), so a change applied then is race-free. */
uint8_t beats_busy(void);
uint8_t beats_running(void);
uint32_t beats_next_us(void); /* due time of the next beat (running) */
uint8_t beats_fired(void); /* a beat fired that beats_poll() has not reported yet */
void beats_set_tempo(uint16_t spm); /* running: the next beat keeps its time, later ones follow spm */
uint32_t beats_start(void);         /* returns t0, the device time of beat 0 */
void beats_stop(void);

extern uint16_t beats_missed; /* beats that could not be armed in time (never expected) */

#endif
