/* Host build of the l3d protocol core: the device on stdin/stdout, for tests.
 *
 * Prints the banner at start, then reads bytes from stdin and writes replies to stdout,
 * ticking a millisecond clock. `l3d_host [pwm_max]`; exits when stdin closes.
 */
#define _POSIX_C_SOURCE 200809L
#include <poll.h>
#include <stdlib.h>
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

int main(int argc, char **argv)
{
    static l3d_t dev;
    dev.write = out;
    dev.pwm = pwm;
    dev.save = 0;
    dev.user = 0;
    dev.pwm_max = (uint16_t)(argc > 1 ? atoi(argv[1]) : 1023);
    dev.firmware = "1.0.0-host";
    l3d_init(&dev, 0, 0, now_ms());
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
