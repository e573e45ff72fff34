/* Metronome wire protocol v1 (docs/metronome.md, docs/firmware.md): framing, checksums,
 * commands and replies, and the FRAMES and CRC16 extensions announced by CAPS. Lines are
 * BODY*HH, HH the XOR of BODY's bytes in upper-case hex; after CRC16 ON they are BODY*HHHH,
 * HHHH the CRC-16/CCITT-FALSE of BODY, until the next HELLO. */
#ifndef METRONOME_PROTOCOL_H
#define METRONOME_PROTOCOL_H

#include <stdint.h>

#include "beats.h"

#define LINE_MAX 64 /* bytes accepted before '\n' (a trailing '\r' counts) */
#define MIN_SPM 30
#define MAX_SPM 600
#ifndef FW_VERSION
#define FW_VERSION "avr-1.2"
#endif

typedef struct {
    uint8_t buf[LINE_MAX];
    uint8_t len;
    uint8_t discarding; /* over-long line: drop bytes up to the next '\n' */
    uint32_t stamp_us;  /* device time its '\n' arrived */
} line_t;

/* Every line the device received lands in exactly one counter. */
typedef struct {
    uint16_t good, bad_checksum, missing_checksum, too_long, not_ascii, empty;
    uint16_t weak_checksum; /* an XOR8 line (not HELLO) while CRC16 is on */
} protocol_stats_t;

extern protocol_stats_t protocol_stats;

/* Feed one received byte; returns 1 when a complete line (without terminator) is in *line. */
uint8_t line_feed(line_t *line, uint8_t c, uint32_t stamp_us);
/* Check and execute a complete line. Returns 0 when it must be retried later (a schedule
 * change while a beat is armed), 1 when done (answered, or dropped and counted). */
uint8_t protocol_handle(line_t *line);
void protocol_send_beat(const beat_t *beat);

#endif
