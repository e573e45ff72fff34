#include <avr/pgmspace.h>
#include <stdlib.h>
#include <string.h>
#include <util/crc16.h>

#include "beats.h"
#include "clock.h"
#include "protocol.h"
#include "trigger.h"
#include "uart.h"

#define WORD_ECHO_MAX 40 /* echoed words are cut so a reply stays within 64 bytes */

protocol_stats_t protocol_stats;

/* CRC16 extension: lines framed BODY*HHHH (CRC-16/CCITT-FALSE) from CRC16 ON to HELLO */
static uint8_t crc_on;

/* CRC-16/CCITT-FALSE: avr-libc's _crc_xmodem_update (polynomial 0x1021, MSB first) from
 * 0xFFFF; "123456789" gives 0x29B1. */
static uint16_t crc16(const uint8_t *b, uint8_t n)
{
    uint16_t crc = 0xFFFF;
    for (uint8_t i = 0; i < n; i++)
        crc = _crc_xmodem_update(crc, b[i]);
    return crc;
}

/* ---- framing ------------------------------------------------------------------------- */

uint8_t line_feed(line_t *line, uint8_t c, uint32_t stamp_us)
{
    if (c == '\n') {
        uint8_t was_discarding = line->discarding;
        line->discarding = 0;
        if (was_discarding) {
            protocol_stats.too_long++;
            line->len = 0;
            return 0;
        }
        line->stamp_us = stamp_us;
        return 1;
    }
    if (line->discarding)
        return 0;
    if (line->len == LINE_MAX) {
        line->discarding = 1;
        line->len = 0;
        return 0;
    }
    line->buf[line->len++] = c;
    return 0;
}

static uint8_t hex_value(uint8_t c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return 0xFF; /* lower case is not v1 */
}

static uint8_t is_hello(const uint8_t *b, uint8_t n)
{
    return n == 5 && memcmp_P(b, PSTR("HELLO"), 5) == 0;
}

/* Strip and verify the check (XOR8 "*HH" or CRC16 "*HHHH"); returns the body length, or -1
 * (counted) to drop. While CRC16 is on only CRC16 lines pass, but an XOR8 HELLO. */
static int8_t check_frame(const line_t *line)
{
    uint8_t n = line->len;
    if (n && line->buf[n - 1] == '\r')
        n--;
    uint8_t blank = 1;
    for (uint8_t i = 0; i < n; i++) {
        uint8_t c = line->buf[i];
        if (c < 0x20 || c > 0x7E) {
            protocol_stats.not_ascii++;
            return -1;
        }
        if (c != ' ')
            blank = 0;
    }
    if (blank) {
        protocol_stats.empty++;
        return -1;
    }
    uint8_t digits;
    if (n >= 5 && line->buf[n - 5] == '*')
        digits = 4;
    else if (n >= 3 && line->buf[n - 3] == '*')
        digits = 2;
    else {
        protocol_stats.missing_checksum++;
        return -1;
    }
    uint8_t body = n - digits - 1;
    uint16_t want = 0;
    for (uint8_t i = body + 1; i < n; i++) {
        uint8_t v = hex_value(line->buf[i]);
        if (v > 15) {
            protocol_stats.bad_checksum++;
            return -1;
        }
        want = (want << 4) | v;
    }
    uint16_t got;
    if (digits == 4) {
        got = crc16(line->buf, body);
    } else {
        if (crc_on && !is_hello(line->buf, body)) {
            protocol_stats.weak_checksum++;
            return -1;
        }
        uint8_t x = 0;
        for (uint8_t i = 0; i < body; i++)
            x ^= line->buf[i];
        got = x;
    }
    if (got != want) {
        protocol_stats.bad_checksum++;
        return -1;
    }
    return (int8_t)body;
}

/* ---- replies ------------------------------------------------------------------------- */

static uint8_t out[LINE_MAX];
static uint8_t out_len;

static void out_char(uint8_t c)
{
    if (out_len < LINE_MAX - 6) /* room for "*HHHH\n" */
        out[out_len++] = c;
}

static void out_P(const char *s)
{
    char c;
    while ((c = pgm_read_byte(s++)))
        out_char(c);
}

static void out_u32(uint32_t v)
{
    char digits[11];
    ultoa(v, digits, 10);
    for (char *p = digits; *p; p++)
        out_char(*p);
}

/* Echo a received word: printable, no '*', at most WORD_ECHO_MAX bytes. */
static void out_word(const uint8_t *w, uint8_t n)
{
    if (n > WORD_ECHO_MAX)
        n = WORD_ECHO_MAX;
    for (uint8_t i = 0; i < n; i++)
        out_char(w[i] == '*' ? '?' : w[i]);
}

static void out_send(void)
{
    static const char hex[] PROGMEM = "0123456789ABCDEF";
    uint16_t check;
    int8_t shift;
    if (crc_on) {
        check = crc16(out, out_len);
        shift = 12;
    } else {
        uint8_t x = 0;
        for (uint8_t i = 0; i < out_len; i++)
            x ^= out[i];
        check = x;
        shift = 4;
    }
    out[out_len++] = '*';
    for (; shift >= 0; shift -= 4)
        out[out_len++] = pgm_read_byte(&hex[(check >> shift) & 15]);
    out[out_len++] = '\n';
    uart_write(out, out_len);
    out_len = 0;
}

static void reply_frames(void)
{
    out_P(PSTR("OK FRAMES "));
    out_u32(trigger_fps());
    out_char(' ');
    out_u32(trigger_fps() ? trigger_anchor() : clock_us());
    out_send();
}

/* A new frame train is anchored on the next beat while beats run (so beats stay on pulses),
 * else START_LEAD_US from now. */
static uint32_t frames_anchor(void)
{
    uint32_t now = clock_us();
    if (beats_running()) {
        uint32_t t = beats_next_us();
        if ((int32_t)(t - now) > 1000)
            return t;
    }
    return now + START_LEAD_US;
}

static void reply_word_u32(const char *prefix_P, uint32_t v)
{
    out_P(prefix_P);
    out_u32(v);
    out_send();
}

void protocol_send_beat(const beat_t *beat)
{
    out_P(PSTR("BEAT "));
    out_u32(beat->n);
    out_char(' ');
    out_u32(beat->t_us);
    out_send();
}

/* ---- commands ------------------------------------------------------------------------ */

static uint8_t word_is(const uint8_t *w, uint8_t n, const char *name_P)
{
    return n == strlen_P(name_P) && memcmp_P(w, name_P, n) == 0;
}

/* Decimal 1-4 digits, no sign; returns 0xFFFF when it is not one. */
static uint16_t parse_small_uint(const uint8_t *a, uint8_t n)
{
    if (n == 0 || n > 4)
        return 0xFFFF;
    uint16_t v = 0;
    for (uint8_t i = 0; i < n; i++) {
        if (a[i] < '0' || a[i] > '9')
            return 0xFFFF;
        v = v * 10 + (a[i] - '0');
    }
    return v;
}

static void err_P(const char *kind_P, const uint8_t *w, uint8_t n)
{
    out_P(kind_P);
    if (n) {
        out_char(' ');
        out_word(w, n);
    }
    out_send();
}

uint8_t protocol_handle(line_t *line)
{
    int8_t body_len = check_frame(line);
    if (body_len < 0) {
        line->len = 0;
        return 1;
    }
    const uint8_t *b = line->buf;
    uint8_t n = (uint8_t)body_len, i = 0;
    while (i < n && b[i] == ' ')
        i++;
    const uint8_t *word = b + i;
    while (i < n && b[i] != ' ')
        i++;
    uint8_t word_len = (uint8_t)(b + i - word);
    /* the arguments: at most one is meaningful */
    while (i < n && b[i] == ' ')
        i++;
    const uint8_t *arg = b + i;
    while (i < n && b[i] != ' ')
        i++;
    uint8_t arg_len = (uint8_t)(b + i - arg);
    while (i < n && b[i] == ' ')
        i++;
    uint8_t extra = i < n;

    uint8_t schedule = word_is(word, word_len, PSTR("START")) ||
                       word_is(word, word_len, PSTR("STOP")) ||
                       word_is(word, word_len, PSTR("TEMPO")) ||
                       word_is(word, word_len, PSTR("FRAMES"));
    if (schedule && (beats_busy() || !trigger_beat_idle()))
        return 0; /* a beat is armed (< 30 ms away) or pulsing: apply after it, in order */

    protocol_stats.good++;
    line->len = 0;
    uint8_t noargs = arg_len == 0;

    if (word_is(word, word_len, PSTR("TIME"))) {
        if (!noargs)
            err_P(PSTR("ERR ARG"), arg, arg_len);
        else
            reply_word_u32(PSTR("TIME "), line->stamp_us);
    } else if (word_is(word, word_len, PSTR("HELLO"))) {
        if (!noargs) {
            err_P(PSTR("ERR ARG"), arg, arg_len);
        } else {
            crc_on = 0; /* a new host starts on XOR8 */
            out_P(PSTR("HELLO metronome 1 " FW_VERSION));
            out_send();
        }
    } else if (word_is(word, word_len, PSTR("TEMPO"))) {
        uint16_t spm = parse_small_uint(arg, arg_len);
        if (noargs)
            err_P(PSTR("ERR ARG"), word, word_len);
        else if (extra || spm < MIN_SPM || spm > MAX_SPM)
            err_P(PSTR("ERR ARG"), arg, arg_len);
        else {
            beats_set_tempo(spm);
            reply_word_u32(PSTR("OK TEMPO "), spm);
        }
    } else if (word_is(word, word_len, PSTR("START"))) {
        if (!noargs)
            err_P(PSTR("ERR ARG"), arg, arg_len);
        else
            reply_word_u32(PSTR("OK START "), beats_start());
    } else if (word_is(word, word_len, PSTR("STOP"))) {
        if (!noargs) {
            err_P(PSTR("ERR ARG"), arg, arg_len);
        } else {
            beats_stop();
            reply_word_u32(PSTR("OK STOP "), clock_us());
        }
    } else if (word_is(word, word_len, PSTR("CAPS"))) {
        if (!noargs) {
            err_P(PSTR("ERR ARG"), arg, arg_len);
        } else {
            out_P(PSTR("CAPS FRAMES CRC16"));
            out_send();
        }
    } else if (word_is(word, word_len, PSTR("CRC16"))) {
        if (!word_is(arg, arg_len, PSTR("ON")) || extra) {
            err_P(PSTR("ERR ARG"), noargs ? word : arg, noargs ? word_len : arg_len);
        } else {
            crc_on = 1; /* the reply is the first CRC16 line */
            out_P(PSTR("OK CRC16 ON"));
            out_send();
        }
    } else if (word_is(word, word_len, PSTR("FRAMES"))) {
        uint16_t fps = parse_small_uint(arg, arg_len);
        if (noargs) {
            reply_frames(); /* report */
        } else if (extra || fps > FRAMES_MAX_HZ) {
            err_P(PSTR("ERR ARG"), arg, arg_len);
        } else {
            trigger_set_frames(fps, fps ? frames_anchor() : 0);
            reply_frames();
        }
    } else {
        err_P(PSTR("ERR UNKNOWN"), word, word_len);
    }
    return 1;
}
