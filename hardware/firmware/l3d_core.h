/* l3d_core: the backlight's line protocol (hardware/PROTOCOL.md), portable C99.
 *
 * No AVR dependency: the same file runs in the ATmega328P firmware (main.c) and in the host
 * build (host_main.c) that the Python tests drive behind a pseudo-terminal.
 * The caller feeds received bytes with l3d_feed(), advances time with l3d_tick(), and
 * provides callbacks for output bytes, the PWM output and (optionally) persistence.
 */
#ifndef L3D_CORE_H
#define L3D_CORE_H

#include <stdint.h>

#define L3D_PROTOCOL_VERSION 2                 /* 2: GAM, gam=, caps gamma */
#define L3D_MAX_PAYLOAD 80                     /* bytes before "*HH" */
#define L3D_MAX_LINE (L3D_MAX_PAYLOAD + 3)     /* payload + "*HH" */
#define L3D_MAX_FADE_MS 60000u
/* Gamma exponent in hundredths: 1.00 (linear, the default) .. 3.00 */
#define L3D_GAMMA_LINEAR 100u
#define L3D_GAMMA_MIN 100u
#define L3D_GAMMA_MAX 300u

enum {
    L3D_E_CHECKSUM = 1,
    L3D_E_SYNTAX = 2,
    L3D_E_UNKNOWN = 3,
    L3D_E_RANGE = 4,
    L3D_E_TOO_LONG = 5
};

typedef struct l3d l3d_t;

struct l3d {
    /* configuration, set before l3d_init() */
    void (*write)(void *user, const char *data, uint8_t len); /* send bytes */
    void (*pwm)(void *user, uint16_t value);                  /* drive the output */
    void (*save)(void *user, uint8_t power, uint16_t level,
                 uint16_t gamma);                             /* persist, or NULL */
    void *user;
    uint16_t pwm_max;
    const char *firmware; /* version string: printable, no spaces, '*' or '=' */

    /* state */
    uint8_t power;
    uint16_t level;
    uint16_t gamma;    /* hundredths */
    uint16_t out;      /* brightness driven now (fades run in this domain) */
    uint16_t duty;     /* what pwm() got last: l3d_curve(out, pwm_max, gamma) */
    uint32_t log2_max; /* l3d_log2(pwm_max), kept for l3d_curve */
    uint16_t fade_from, fade_to;
    uint32_t fade_t0, fade_ms;
    uint32_t now_ms, boot_ms;

    /* receive buffer */
    char line[L3D_MAX_LINE + 1];
    uint8_t len;
    uint8_t overflow;
};

/* CRC-8, polynomial 0x07, initial value 0 (CRC-8/SMBUS). */
uint8_t l3d_crc8(const char *data, uint8_t len);

/* The gamma curve (PROTOCOL.md, "Gamma curve"): the PWM compare value for brightness
 * `level`, round(pwm_max * (level / pwm_max)^(gamma / 100)) in fixed point; 0 for level 0,
 * at least 1 above, `level` itself for gamma 100, non-decreasing. hardware/gamma.py does the
 * same integer operations. */
uint16_t l3d_curve(uint16_t level, uint16_t pwm_max, uint16_t gamma);

/* Start with the given state (e.g. restored from EEPROM) at time now_ms; a gamma outside
 * L3D_GAMMA_MIN..MAX (an EEPROM without it) starts linear. */
void l3d_init(l3d_t *d, uint8_t power, uint16_t level, uint16_t gamma, uint32_t now_ms);

/* Send the boot banner "READY l3d/2 fw=... pwm_max=...". */
void l3d_banner(l3d_t *d);

/* Feed one received byte. */
void l3d_feed(l3d_t *d, uint8_t byte);

/* Advance time (fades); call often (every millisecond or so). */
void l3d_tick(l3d_t *d, uint32_t now_ms);

/* Send an unsolicited event line "EVT <name> pwr=<0|1> lvl=<n>". */
void l3d_event(l3d_t *d, const char *name);

/* Change state as the PWR / PWM commands do (for local controls such as a button). */
void l3d_set_power(l3d_t *d, uint8_t power, uint32_t fade_ms);
void l3d_set_level(l3d_t *d, uint16_t level, uint32_t fade_ms);
/* Change the gamma (hundredths, L3D_GAMMA_MIN..MAX) as the GAM command does: the output
 * follows at once, a fade in progress goes on through the new curve. */
void l3d_set_gamma(l3d_t *d, uint16_t gamma);

#endif
