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
    put_s(o, " gam=");
    put_u(o, d->gamma);
}

/* --- gamma curve ----------------------------------------------------------------------- */
/* duty = round(max * (level / max)^(gamma / 100)) = round(max * 2^-t) with
 * t = (log2(max) - log2(level)) * gamma / 100, all in fixed point with FRAC_BITS fractional
 * bits (log2(65535) * 300 < 2^32). hardware/gamma.py mirrors every operation. */
#define FRAC_BITS 18

/* round(2^32 * 2^-(2^-k)) for k = 1..FRAC_BITS (Q0.32) */
static const uint32_t exp2_steps[FRAC_BITS] = {
    3037000500u, 3611622603u, 3938502376u, 4112874773u, 4202935003u, 4248701965u,
    4271771996u, 4283353945u, 4289156690u, 4292061010u, 4293513907u, 4294240540u,
    4294603903u, 4294785595u, 4294876445u, 4294921870u, 4294944583u, 4294955939u,
};

/* Keeps a 16-bit value in 16-bit registers: after inlining, avr-gcc would otherwise multiply
 * the halves of a 32-bit value 32 x 32 bit (__mulsi3) instead of 16 x 16 -> 32 (__umulhisi3,
 * half the time). */
#if defined(__GNUC__) && defined(__AVR__)
#define KEEP_U16(x) __asm__("" : "+r"(x))
#else
#define KEEP_U16(x) ((void)0)
#endif

/* a * b >> 32 (Q0.32) from the three products of 16-bit halves that reach bit 32, each
 * truncated: 16 x 16 -> 32 bit multiplies and byte shifts only, cheap on the AVR. */
static uint32_t mul_q32(uint32_t a, uint32_t b)
{
    uint16_t ah = (uint16_t)(a >> 16), al = (uint16_t)a;
    uint16_t bh = (uint16_t)(b >> 16), bl = (uint16_t)b;
    KEEP_U16(ah);
    KEEP_U16(al);
    KEEP_U16(bh);
    KEEP_U16(bl);
    return (uint32_t)ah * bh + ((uint32_t)ah * bl >> 16) + ((uint32_t)al * bh >> 16);
}

/* mul_q32(y, y) with one product less (the two cross products are equal) */
static uint32_t square_q32(uint32_t y)
{
    uint16_t h = (uint16_t)(y >> 16), l = (uint16_t)y;
    KEEP_U16(h);
    KEEP_U16(l);
    return (uint32_t)h * h + (((uint32_t)h * l >> 16) << 1);
}

/* log2(x) * 2^FRAC_BITS (about 1 unit low) for x >= 1: half the mantissa, in [0.5, 1)
 * (Q0.32), squared FRAC_BITS times; a square that reaches 0.5 gives a 1 bit, else it is
 * doubled. */
static uint32_t log2_fixed(uint16_t x)
{
    if (x == 0)
        return 0;
    uint8_t e = 15;
    while (!(x & 0x8000u)) {
        x = (uint16_t)(x << 1);
        e--;
    }
    uint32_t y = (uint32_t)x << 16;
    uint32_t r = e;
    for (uint8_t i = 0; i < FRAC_BITS; i++) {
        y = square_q32(y);
        r <<= 1;
        if (y & 0x80000000u)
            r |= 1;
        else
            y <<= 1;
    }
    return r;
}

/* 2^-(t / 2^FRAC_BITS) in Q0.32 (just under 1.0 for t = 0): the product of the steps of
 * t's fractional bits, shifted by its integer part. */
static uint32_t exp2_neg_fixed(uint32_t t)
{
    uint32_t n = t >> FRAC_BITS;
    if (n >= 32)
        return 0;
    uint32_t r = 0xFFFFFFFFu;
    uint32_t bits = t << (32 - FRAC_BITS); /* the fractional bits, highest first */
    for (uint8_t k = 0; k < FRAC_BITS; k++, bits <<= 1)
        if (bits & 0x80000000u)
            r = mul_q32(r, exp2_steps[k]);
    return r >> n;
}

static uint16_t curve(uint16_t level, uint16_t max, uint32_t log2_max, uint16_t gamma)
{
    if (level == 0)
        return 0;
    if (level >= max)
        return max;
    if (gamma == L3D_GAMMA_LINEAR)
        return level;
    uint32_t t = (log2_max - log2_fixed(level)) * gamma / 100u;
    uint32_t r = exp2_neg_fixed(t); /* round(r * max / 2^32), from r's 16-bit halves: */
    uint32_t duty = ((r >> 16) * max + (((r & 0xFFFFu) * max) >> 16) + 0x8000u) >> 16;
    return duty ? (uint16_t)duty : 1; /* a level above 0 lights at least one step */
}

uint16_t l3d_curve(uint16_t level, uint16_t pwm_max, uint16_t gamma)
{
    return curve(level, pwm_max, log2_fixed(pwm_max), gamma);
}

/* --- state ----------------------------------------------------------------------------- */
/* Drive brightness `out`: the PWM gets its value through the gamma curve. */
static void drive(l3d_t *d, uint16_t out)
{
    d->out = out;
    uint16_t duty = curve(out, d->pwm_max, d->log2_max, d->gamma);
    if (duty != d->duty) {
        d->duty = duty;
        d->pwm(d->user, duty);
    }
}

static void save(l3d_t *d)
{
    if (d->save)
        d->save(d->user, d->power, d->level, d->gamma);
}

/* Fades run in the brightness domain (perceptually even steps with a gamma curve). */
static void fade_to(l3d_t *d, uint16_t target, uint32_t fade_ms)
{
    d->fade_from = d->out;
    d->fade_to = target;
    d->fade_t0 = d->now_ms;
    d->fade_ms = fade_ms;
    if (fade_ms == 0)
        drive(d, target);
}

void l3d_set_power(l3d_t *d, uint8_t power, uint32_t fade_ms)
{
    d->power = power ? 1 : 0;
    save(d);
    fade_to(d, d->power ? d->level : 0, fade_ms);
}

void l3d_set_level(l3d_t *d, uint16_t level, uint32_t fade_ms)
{
    d->level = level;
    save(d);
    fade_to(d, d->power ? d->level : 0, fade_ms);
}

void l3d_set_gamma(l3d_t *d, uint16_t gamma)
{
    d->gamma = gamma;
    save(d);
    drive(d, d->out);
}

void l3d_init(l3d_t *d, uint8_t power, uint16_t level, uint16_t gamma, uint32_t now_ms)
{
    d->power = power ? 1 : 0;
    d->level = level > d->pwm_max ? d->pwm_max : level;
    d->gamma = gamma < L3D_GAMMA_MIN || gamma > L3D_GAMMA_MAX ? L3D_GAMMA_LINEAR : gamma;
    d->log2_max = log2_fixed(d->pwm_max);
    d->now_ms = d->boot_ms = now_ms;
    d->len = 0;
    d->overflow = 0;
    d->out = d->fade_from = d->fade_to = d->power ? d->level : 0;
    d->fade_t0 = now_ms;
    d->fade_ms = 0;
    d->duty = curve(d->out, d->pwm_max, d->log2_max, d->gamma);
    d->pwm(d->user, d->duty);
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
    } else { /* from + span * elapsed / fade_ms, truncated toward `from`; fits 32 bits */
        uint16_t a = d->fade_from, b = d->fade_to;
        uint32_t step = (uint32_t)(b > a ? b - a : a - b) * elapsed / d->fade_ms;
        v = (uint16_t)(b > a ? a + step : a - step);
    }
    if (v != d->out)
        drive(d, v);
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
        put_s(&o, d->save ? " caps=fade,persist,gamma" : " caps=fade,gamma");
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
    } else if (vlen == 3 && memcmp(verb, "GAM", 3) == 0) {
        if (na > 1) {
            reply_err(d, seq, L3D_E_SYNTAX);
            return;
        }
        if (na == 1) {
            if (args[0] < (int32_t)L3D_GAMMA_MIN || args[0] > (int32_t)L3D_GAMMA_MAX) {
                reply_err(d, seq, L3D_E_RANGE);
                return;
            }
            l3d_set_gamma(d, (uint16_t)args[0]);
        }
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
