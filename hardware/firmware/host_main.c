/* Host build of the l3d protocol core: the device on stdin/stdout, for tests.
 *
 * `l3d_host [pwm_max]`: prints the banner at start, then reads bytes from stdin and writes
 * replies to stdout, ticking a millisecond clock; exits when stdin closes.
 * `l3d_host --curve GAMMA|all [pwm_max]`: prints the gamma curve's PWM values for the levels
 * 0..pwm_max (l3d_curve, gamma in hundredths) on one line, for `all` one line per gamma
 * 100..300, and exits.
 */
#define _POSIX_C_SOURCE 200809L
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "l3d_core.h"

static uint32_t now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint32_t)((uint64_t)ts.tv_sec * 1000u + (uint64_t)ts.tv_nsec / 1000000u);
}

static void out(void *user, const char *data, uint8_t len)
{
    (void)user;
    while (len) {
        ssize_t n = write(1, data, len);
        if (n <= 0)
            exit(1);
        data += n;
        len = (uint8_t)(len - n);
    }
}

static void pwm(void *user, uint16_t value)
{
    (void)user;
    (void)value;
}

static int print_curve(int argc, char **argv)
{
    int all = argc > 2 && strcmp(argv[2], "all") == 0;
    long gamma = argc > 2 ? strtol(argv[2], NULL, 10) : 0;
    long max = argc > 3 ? strtol(argv[3], NULL, 10) : 1023;
    if (all)
        gamma = L3D_GAMMA_MIN;
    if (gamma < (long)L3D_GAMMA_MIN || gamma > (long)L3D_GAMMA_MAX || max < 1 || max > 65535) {
        fprintf(stderr, "usage: l3d_host --curve GAMMA(%u..%u)|all [PWM_MAX(1..65535)]\n",
                L3D_GAMMA_MIN, L3D_GAMMA_MAX);
        return 2;
    }
    for (long g = gamma; g <= (all ? (long)L3D_GAMMA_MAX : gamma); g++)
        for (long level = 0; level <= max; level++)
            printf("%u%c", l3d_curve((uint16_t)level, (uint16_t)max, (uint16_t)g),
                   level == max ? '\n' : ' ');
    return fflush(stdout) == 0 ? 0 : 1;
}

int main(int argc, char **argv)
{
    if (argc > 1 && strcmp(argv[1], "--curve") == 0)
        return print_curve(argc, argv);
    static l3d_t dev;
    dev.write = out;
    dev.pwm = pwm;
    dev.save = 0;
    dev.user = 0;
    dev.pwm_max = (uint16_t)(argc > 1 ? atoi(argv[1]) : 1023);
    dev.firmware = "1.1.0-host";
    l3d_init(&dev, 0, 0, L3D_GAMMA_LINEAR, now_ms());
    l3d_banner(&dev);
    struct pollfd p = {0, POLLIN, 0};
    char buf[256];
    for (;;) {
        int r = poll(&p, 1, 1);
        l3d_tick(&dev, now_ms());
        if (r > 0) {
            ssize_t n = read(0, buf, sizeof buf);
            if (n <= 0)
                return 0;
            for (ssize_t i = 0; i < n; i++) {
                l3d_tick(&dev, now_ms());
                l3d_feed(&dev, (uint8_t)buf[i]);
            }
        }
    }
}
