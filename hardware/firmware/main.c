/* Reference firmware: ATmega328P (Arduino Uno / Nano, 16 MHz) backlight dimmer.
 *
 * - UART 57600 baud 8N1 (USB serial of the board), l3d line protocol (l3d_core.c).
 * - PWM on OC1A = PB1 = Arduino D9: Timer1 fast PWM, 10 bit (0..1023), 15.6 kHz, into the
 *   gate of a logic-level N-MOSFET (e.g. IRLZ44N, 100 ohm gate resistor, 10 k pull-down)
 *   that switches the 12 V LED strip's ground.
 * - Optional push button on PD2 = D2 to ground: toggles power, sends "EVT BUTTON ...".
 * - Power, level and gamma are kept in EEPROM (written only when they change); an EEPROM
 *   written by firmware 1.0 (no gamma yet: erased bytes) starts linear.
 *
 * Build: make (needs gcc-avr, avr-libc); flash: make flash PORT=/dev/ttyACM0.
 */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "l3d_core.h"

#ifndef F_CPU
#define F_CPU 16000000UL
#endif
#define BAUD 57600UL
#define PWM_MAX 1023u
#define FW_VERSION "1.1.0"
#define EE_MAGIC 0xB1

static volatile uint32_t millis_count;
static volatile uint8_t rx_buf[64];
static volatile uint8_t rx_head, rx_tail;

ISR(TIMER0_COMPA_vect) { millis_count++; }

ISR(USART_RX_vect)
{
    uint8_t c = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1) & 63);
    if (next != rx_tail) { /* drop on overflow: the host retries */
        rx_buf[rx_head] = c;
        rx_head = next;
    }
}

static uint32_t millis(void)
{
    uint32_t m;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { m = millis_count; }
    return m;
}

static void uart_write(void *user, const char *data, uint8_t len)
{
    (void)user;
    while (len--) {
        while (!(UCSR0A & _BV(UDRE0)))
            ;
        UDR0 = (uint8_t)*data++;
    }
}

static void pwm_write(void *user, uint16_t value)
{
    (void)user;
    if (value == 0) { /* fast PWM at 0 still spikes once per period: disconnect, drive low */
        TCCR1A &= (uint8_t)~_BV(COM1A1);
        PORTB &= (uint8_t)~_BV(PB1);
    } else {
        OCR1A = value;
        TCCR1A |= _BV(COM1A1);
    }
}

static uint8_t *const ee_magic = (uint8_t *)0;
static uint8_t *const ee_power = (uint8_t *)1;
static uint16_t *const ee_level = (uint16_t *)2;
static uint16_t *const ee_gamma = (uint16_t *)4; /* hundredths; 0xFFFF (erased): linear */

static void save(void *user, uint8_t power, uint16_t level, uint16_t gamma)
{
    (void)user;
    eeprom_update_byte(ee_magic, EE_MAGIC);
    eeprom_update_byte(ee_power, power);
    eeprom_update_word(ee_level, level);
    eeprom_update_word(ee_gamma, gamma);
}

static l3d_t dev;

int main(void)
{
    /* UART, double speed: UBRR = F_CPU / (8 * BAUD) - 1 = 33.7 -> 34 (-0.8 %) */
    UCSR0A = _BV(U2X0);
    UBRR0 = (uint16_t)((F_CPU + 4 * BAUD) / (8 * BAUD) - 1);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);

    /* Timer0: 1 ms tick (CTC, /64, 250 counts) */
    TCCR0A = _BV(WGM01);
    TCCR0B = _BV(CS01) | _BV(CS00);
    OCR0A = 249;
    TIMSK0 = _BV(OCIE0A);

    /* Timer1: fast PWM 10 bit (mode 7), no prescaler; output PB1 */
    DDRB |= _BV(PB1);
    PORTB &= (uint8_t)~_BV(PB1);
    TCCR1A = _BV(WGM11) | _BV(WGM10);
    TCCR1B = _BV(WGM12) | _BV(CS10);

    /* Button on PD2 with pull-up */
    DDRD &= (uint8_t)~_BV(PD2);
    PORTD |= _BV(PD2);

    uint8_t power = 0;
    uint16_t level = 0;
    uint16_t gamma = L3D_GAMMA_LINEAR;
    if (eeprom_read_byte(ee_magic) == EE_MAGIC) {
        power = eeprom_read_byte(ee_power) ? 1 : 0;
        level = eeprom_read_word(ee_level);
        if (level > PWM_MAX)
            level = PWM_MAX;
        gamma = eeprom_read_word(ee_gamma); /* l3d_init takes an invalid one as linear */
    }

    dev.write = uart_write;
    dev.pwm = pwm_write;
    dev.save = save;
    dev.user = 0;
    dev.pwm_max = PWM_MAX;
    dev.firmware = FW_VERSION;
    sei();
    l3d_init(&dev, power, level, gamma, millis());
    l3d_banner(&dev);

    uint8_t button_prev = 1;
    uint32_t button_t = 0;
    for (;;) {
        uint32_t now = millis();
        l3d_tick(&dev, now);
        while (rx_tail != rx_head) {
            uint8_t c = rx_buf[rx_tail];
            rx_tail = (uint8_t)((rx_tail + 1) & 63);
            l3d_feed(&dev, c);
        }
        uint8_t button = (PIND & _BV(PD2)) ? 1 : 0;
        if (button != button_prev && now - button_t > 30) { /* 30 ms debounce */
            button_t = now;
            button_prev = button;
            if (!button) {
                l3d_set_power(&dev, !dev.power, 300);
                l3d_event(&dev, "BUTTON");
            }
        }
    }
}
