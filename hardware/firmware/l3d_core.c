/* l3d_core: see l3d_core.h and hardware/PROTOCOL.md. Portable C99, no allocation. */
#include "l3d_core.h"

#include <string.h>

static const char *const error_text[] = {
    "", "checksum", "syntax", "unknown command", "out of range", "line too long",
};

uint8_t l3d_crc8(const char *data, uint8_t len)
{
    uint8_t crc = 0;
    for (uint8_t i = 0; i < len; i++) {
        crc ^= (uint8_t)data[i];
        for (uint8_t b = 0; b < 8; b++)
            crc = (crc & 0x80) ? (uint8_t)((crc << 1) ^ 0x07) : (uint8_t)(crc << 1);
    }
    return crc;
}

/* --- output -------------------------------------------------------------------------- */
typedef struct {
    char buf[L3D_MAX_LINE + 2 + 8];
    uint8_t n;
} out_t;

static void put_s(out_t *o, const char *s)
{
    while (*s && o->n < L3D_MAX_PAYLOAD)
        o->buf[o->n++] = *s++;
}

static void put_u(out_t *o, uint32_t v)
{
    char tmp[10];
    uint8_t k = 0;
    do {
        tmp[k++] = (char)('0' + v % 10);
        v /= 10;
    } while (v);
    while (k && o->n < L3D_MAX_PAYLOAD)
        o->buf[o->n++] = tmp[--k];
}

static void send(l3d_t *d, out_t *o)
{
    static const char hex[] = "0123456789ABCDEF";
    uint8_t crc = l3d_crc8(o->buf, o->n);
    o->buf[o->n++] = '*';
    o->buf[o->n++] = hex[crc >> 4];
    o->buf[o->n++] = hex[crc & 15];
    o->buf[o->n++] = '\r';
    o->buf[o->n++] = '\n';
    d->write(d->user, o->buf, o->n);
}

static void reply_err(l3d_t *d, int32_t seq, uint8_t code)
{
    out_t o = {{0}, 0};
    put_s(&o, "ERR ");
    if (seq < 0)
        put_s(&o, "-");
    else
        put_u(&o, (uint32_t)seq);
    put_s(&o, " ");
    put_u(&o, code);
    put_s(&o, " ");
    put_s(&o, error_text[code]);
    send(d, &o);
}

static void put_state(l3d_t *d, out_t *o)
{
    put_s(o, " pwr=");
    put_u(o, d->power);
    put_s(o, " lvl=");
    put_u(o, d->level);
    put_s(o, " out=");
    put_u(o, d->out);
    put_s(o, " up=");
    put_u(o, d->now_ms - d->boot_ms);
}

/* --- state ----------------------------------------------------------------------------- */
static void fade_to(l3d_t *d, uint16_t target, uint32_t fade_ms)
{
    d->fade_from = d->out;
    d->fade_to = target;
    d->fade_t0 = d->now_ms;
    d->fade_ms = fade_ms;
    if (fade_ms == 0) {
        d->out = target;
        d->pwm(d->user, target);
    }
}

void l3d_set_power(l3d_t *d, uint8_t power, uint32_t fade_ms)
{
    d->power = power ? 1 : 0;
    if (d->save)
        d->save(d->user, d->power, d->level);
    fade_to(d, d->power ? d->level : 0, fade_ms);
}

void l3d_set_level(l3d_t *d, uint16_t level, uint32_t fade_ms)
{
    d->level = level;
    if (d->save)
        d->save(d->user, d->power, d->level);
    fade_to(d, d->power ? d->level : 0, fade_ms);
}

void l3d_init(l3d_t *d, uint8_t power, uint16_t level, uint32_t now_ms)
{
    d->power = power ? 1 : 0;
    d->level = level > d->pwm_max ? d->pwm_max : level;
    d->now_ms = d->boot_ms = now_ms;
    d->len = 0;
    d->overflow = 0;
    d->out = 0;
    fade_to(d, d->power ? d->level : 0, 0);
}

void l3d_tick(l3d_t *d, uint32_t now_ms)
{
    d->now_ms = now_ms;
    if (d->out == d->fade_to)
        return;
    uint32_t elapsed = now_ms - d->fade_t0;
    uint16_t v;
    if (elapsed >= d->fade_ms) {
        v = d->fade_to;
    } else {
        int32_t span = (int32_t)d->fade_to - (int32_t)d->fade_from;
        v = (uint16_t)((int32_t)d->fade_from +
                       (int32_t)((int64_t)span * (int64_t)elapsed / (int64_t)d->fade_ms));
    }
    if (v != d->out) {
        d->out = v;
        d->pwm(d->user, v);
    }
}

void l3d_banner(l3d_t *d)
{
    out_t o = {{0}, 0};
    put_s(&o, "READY l3d/");
    put_u(&o, L3D_PROTOCOL_VERSION);
    put_s(&o, " fw=");
    put_s(&o, d->firmware);
    put_s(&o, " pwm_max=");
    put_u(&o, d->pwm_max);
    send(d, &o);
}

void l3d_event(l3d_t *d, const char *name)
{
    out_t o = {{0}, 0};
    put_s(&o, "EVT ");
    put_s(&o, name);
    put_s(&o, " pwr=");
    put_u(&o, d->power);
    put_s(&o, " lvl=");
    put_u(&o, d->level);
    send(d, &o);
}

/* --- parsing --------------------------------------------------------------------------- */
static int hexval(char c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1;
}

/* Parse a decimal 0..65535 without leading zeros from s[0..n); -1 if invalid. */
static int32_t parse_uint(const char *s, uint8_t n)
{
    if (n == 0 || n > 5 || (s[0] == '0' && n > 1))
        return -1;
    int32_t v = 0;
    for (uint8_t i = 0; i < n; i++) {
        if (s[i] < '0' || s[i] > '9')
            return -1;
        v = v * 10 + (s[i] - '0');
    }
    return v > 65535 ? -1 : v;
}

static void handle_line(l3d_t *d, const char *line, uint8_t len)
{
    /* frame: PAYLOAD*HH */
    const char *star = 0;
    for (uint8_t i = 0; i < len; i++)
        if (line[i] == '*')
            star = line + i;
    if (!star || (line + len) - star != 3) {
        reply_err(d, -1, L3D_E_CHECKSUM);
        return;
    }
    int hi = hexval(star[1]), lo = hexval(star[2]);
    uint8_t plen = (uint8_t)(star - line);
    if (hi < 0 || lo < 0 || (uint8_t)(hi * 16 + lo) != l3d_crc8(line, plen)) {
        reply_err(d, -1, L3D_E_CHECKSUM);
        return;
    }
    if (plen == 0) {
        reply_err(d, -1, L3D_E_SYNTAX);
        return;
    }
    for (uint8_t i = 0; i < plen; i++)
        if ((uint8_t)line[i] < 0x20 || (uint8_t)line[i] > 0x7E) {
            reply_err(d, -1, L3D_E_SYNTAX);
            return;
        }

    /* tokens split on single spaces */
    uint8_t start[7], tlen[7], nt = 0;
    uint8_t s = 0;
    for (uint8_t i = 0; i <= plen; i++) {
        if (i == plen || line[i] == ' ') {
            if (nt == 7) {
                reply_err(d, -1, L3D_E_SYNTAX);
                return;
            }
            start[nt] = s;
            tlen[nt] = (uint8_t)(i - s);
            nt++;
            s = (uint8_t)(i + 1);
        }
    }
    if (nt < 2 || nt > 6) {
        reply_err(d, -1, L3D_E_SYNTAX);
        return;
    }
    int32_t seq = parse_uint(line + start[0], tlen[0]);
    if (seq < 1) {
        reply_err(d, -1, L3D_E_SYNTAX);
        return;
    }
    const char *verb = line + start[1];
    uint8_t vlen = tlen[1];
    if (vlen < 1 || vlen > 8) {
        reply_err(d, seq, L3D_E_SYNTAX);
        return;
    }
    for (uint8_t i = 0; i < vlen; i++)
        if (verb[i] < 'A' || verb[i] > 'Z') {
            reply_err(d, seq, L3D_E_SYNTAX);
            return;
        }
    int32_t args[4];
    uint8_t na = (uint8_t)(nt - 2);
    for (uint8_t k = 0; k < na; k++) {
        args[k] = parse_uint(line + start[k + 2], tlen[k + 2]);
        if (args[k] < 0) {
            reply_err(d, seq, L3D_E_SYNTAX);
            return;
        }
    }

    out_t o = {{0}, 0};
    if (vlen == 3 && memcmp(verb, "VER", 3) == 0) {
        if (na) {
            reply_err(d, seq, L3D_E_SYNTAX);
            return;
        }
        put_s(&o, "OK ");
        put_u(&o, (uint32_t)seq);
        put_s(&o, " proto=");
        put_u(&o, L3D_PROTOCOL_VERSION);
        put_s(&o, " fw=");
        put_s(&o, d->firmware);
        put_s(&o, " pwm_max=");
        put_u(&o, d->pwm_max);
        put_s(&o, d->save ? " caps=fade,persist" : " caps=fade");
        send(d, &o);
        return;
    }
    if (vlen == 3 && memcmp(verb, "GET", 3) == 0) {
        if (na) {
            reply_err(d, seq, L3D_E_SYNTAX);
            return;
        }
    } else if (vlen == 3 && (memcmp(verb, "PWR", 3) == 0 || memcmp(verb, "PWM", 3) == 0)) {
        uint8_t is_pwr = verb[2] == 'R';
        if (na < 1 || na > 2) {
            reply_err(d, seq, L3D_E_SYNTAX);
            return;
        }
        int32_t value = args[0], fade = na == 2 ? args[1] : 0;
        int32_t limit = is_pwr ? 1 : d->pwm_max;
        if (value > limit || fade > (int32_t)L3D_MAX_FADE_MS) {
            reply_err(d, seq, L3D_E_RANGE);
            return;
        }
        if (is_pwr)
            l3d_set_power(d, (uint8_t)value, (uint32_t)fade);
        else
            l3d_set_level(d, (uint16_t)value, (uint32_t)fade);
    } else {
        reply_err(d, seq, L3D_E_UNKNOWN);
        return;
    }
    put_s(&o, "OK ");
    put_u(&o, (uint32_t)seq);
    put_state(d, &o);
    send(d, &o);
}

void l3d_feed(l3d_t *d, uint8_t byte)
{
    if (byte == '\r')
        return; /* CR is ignored anywhere */
    if (byte == '\n') {
        if (d->overflow)
            reply_err(d, -1, L3D_E_TOO_LONG);
        else if (d->len)
            handle_line(d, d->line, d->len);
        d->len = 0;
        d->overflow = 0;
        return;
    }
    if (d->len >= L3D_MAX_LINE) {
        d->overflow = 1;
        return;
    }
    d->line[d->len++] = (char)byte;
}
