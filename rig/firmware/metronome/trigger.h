/* The TRIGGER output (PB2 = OC1B [D10]): a TRIGGER_US pulse at each beat, or, while a frame
 * rate is set (protocol command FRAMES), a pulse train at that rate for cameras that take an
 * external trigger (genlock). Both are driven by Timer1's compare unit B, on the same timer
 * as the device clock and the beats, so every edge lands on its exact timer tick.
 *
 * Frame pulse k of a train anchored at t_a rises at
 *
 *     t_k = t_a + round(k * 1e6 / fps) us        (k = 0, 1, ...; round half up)
 *
 * and is high for min(TRIGGER_US, period / 2). The train keeps its anchor until the next
 * FRAMES command; START puts beat 0 on one of its pulses (trigger_first_frame_after). */
#ifndef METRONOME_TRIGGER_H
#define METRONOME_TRIGGER_H

#include <stdint.h>

#define FRAMES_MAX_HZ 1000U

void trigger_init(void);
/* Beat mode (no frame train): arm a TRIGGER_US pulse at `tick` (interrupts masked). */
void trigger_arm_beat_isr(uint16_t tick);
/* 1 when the beat pulse is not in use: no frame train and no beat pulse pending. */
uint8_t trigger_beat_idle(void);
uint8_t trigger_beat_mode(void);
/* Start (fps 1..FRAMES_MAX_HZ) or stop (fps 0) the frame train, anchored at t_a (>= 1 ms
 * ahead). A pulse that is high finishes first. */
void trigger_set_frames(uint16_t fps, uint32_t t_a);
uint16_t trigger_fps(void);
uint32_t trigger_anchor(void);
/* The first pulse of the running train at or after t_us (only with a train). */
uint32_t trigger_first_frame_after(uint32_t t_us);

extern uint16_t trigger_frames_missed; /* pulses that could not be armed in time (never expected) */

#endif
