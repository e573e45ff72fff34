#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "clock.h"
#include "uart.h"

#define RX_SIZE 128 /* powers of two: the indices wrap with a mask */
#define STAMP_SIZE 16
#define TX_SIZE 128

static volatile uint8_t rx_buf[RX_SIZE], rx_head, rx_tail;
static volatile uint32_t stamps[STAMP_SIZE];
static volatile uint8_t stamp_head, stamp_tail;
static volatile uint8_t tx_buf[TX_SIZE], tx_head, tx_tail;
volatile uint16_t uart_rx_overruns;

void uart_init(void)
{
    /* U2X: UBRR = F_CPU / (8 * BAUD) - 1 = 16 gives 117647 baud (+2.1 %), what the Uno's
     * bootloader and Arduino core use; the USB bridge tolerates it. */
    UCSR0A = _BV(U2X0);
    UBRR0 = (uint16_t)(F_CPU / (8UL * BAUD) - 1);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00); /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

ISR(USART_RX_vect)
{
    uint8_t status = UCSR0A; /* error flags belong to the byte in UDR0: read them first */
    uint8_t c = UDR0;
    if (status & (_BV(FE0) | _BV(DOR0)))
        c = 0; /* a framing error or a lost byte: poison the line so it is dropped */
    uint8_t next = (rx_head + 1) & (RX_SIZE - 1);
    if (next == rx_tail) {
        uart_rx_overruns++;
        return;
    }
    if (c == '\n') {
        uint8_t snext = (stamp_head + 1) & (STAMP_SIZE - 1);
        if (snext == stamp_tail) { /* too many short lines queued: lose this terminator */
            uart_rx_overruns++;
            return;
        }
        stamps[stamp_head] = clock_us_isr();
        stamp_head = snext;
    }
    rx_buf[rx_head] = c;
    rx_head = next;
}

uint8_t uart_rx_pending(void) { return rx_tail != rx_head; }

uint8_t uart_getc(uint8_t *c, uint32_t *stamp_us)
{
    if (rx_tail == rx_head)
        return 0;
    *c = rx_buf[rx_tail];
    rx_tail = (rx_tail + 1) & (RX_SIZE - 1);
    if (*c == '\n') {
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { *stamp_us = stamps[stamp_tail]; }
        stamp_tail = (stamp_tail + 1) & (STAMP_SIZE - 1);
    }
    return 1;
}

ISR(USART_UDRE_vect)
{
    if (tx_tail == tx_head) {
        UCSR0B &= ~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (tx_tail + 1) & (TX_SIZE - 1);
}

void uart_write(const uint8_t *buf, uint8_t len)
{
    while (len--) {
        uint8_t next = (tx_head + 1) & (TX_SIZE - 1);
        while (next == tx_tail)
            ; /* ring full: the UDRE interrupt drains it */
        tx_buf[tx_head] = *buf++;
        tx_head = next;
        UCSR0B |= _BV(UDRIE0);
    }
}
