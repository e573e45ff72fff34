/* UART0 at 115200 8N1 with interrupt-driven receive and transmit rings.
 * The receive interrupt stamps every '\n' with the device clock, so a TIME reply carries the
 * instant its request ended, not the instant the main loop got round to it. */
#ifndef METRONOME_UART_H
#define METRONOME_UART_H

#include <stdint.h>

#define BAUD 115200UL

void uart_init(void);
/* Next received byte into *c (and, for '\n', its arrival time into *stamp_us); 0 if none. */
uint8_t uart_getc(uint8_t *c, uint32_t *stamp_us);
uint8_t uart_rx_pending(void);
/* Queue bytes for sending; waits while the transmit ring is full. */
void uart_write(const uint8_t *buf, uint8_t len);

extern volatile uint16_t uart_rx_overruns; /* bytes lost because the receive ring was full */

#endif
