/* Pin map (ATmega328P; Arduino Uno/Nano names in brackets). See docs/firmware.md.
 *   LED      PB1 = OC1A [D9]   high for FLASH_US from each beat, set by Timer1 compare A
 *   TRIGGER  PB2 = OC1B [D10]  high for TRIGGER_US from each beat, set by Timer1 compare B
 *   CLICK    PD4      [D4]     CLICK_HZ square-wave burst for CLICK_US from each beat
 *   UART0    PD0 RXD [D0], PD1 TXD [D1] at 115200 8N1 (the Uno's USB serial bridge) */
#ifndef METRONOME_PINS_H
#define METRONOME_PINS_H

#include <avr/io.h>

#define LED_DDR DDRB
#define LED_BIT PB1
#define TRIGGER_DDR DDRB
#define TRIGGER_BIT PB2
#define CLICK_DDR DDRD
#define CLICK_PORT PORTD
#define CLICK_BIT PD4

#endif
