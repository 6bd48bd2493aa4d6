/* A machine whose wall clock is off, for one process: LD_PRELOAD this library and point
 * IGBT_CLOCK_SKEW_FILE at a file holding an offset in nanoseconds (e.g. "5000000000\n").
 *
 * CLOCK_REALTIME (and its coarse and TAI variants), gettimeofday() and time() read that much
 * ahead (or behind, when negative); the monotonic clocks and every sleep stay real, as on a
 * machine whose clock is merely set wrong. The file is read again at most every 10 ms, so
 * rewriting it (atomically: write another file, rename it over this one) steps the clock of a
 * running process, as chrony's makestep or `date -s` would.
 *
 * Why not Debian's libfaketime: 0.9.10 breaks Python 3.11's time.sleep() either way. With
 * FAKETIME_DONT_FAKE_MONOTONIC=1 clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME) fails with
 * EINVAL (wolfcw/libfaketime#426); without it sem_clockwait() (threading.Event.wait) hangs
 * (#390). This shim fakes only what a wrong wall clock changes. Built by tests/support/clock_skew.py.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <fcntl.h>
#include <stdlib.h>
#include <sys/time.h>
#include <time.h>
#include <unistd.h>

typedef int (*clock_gettime_fn)(clockid_t, struct timespec *);

static clock_gettime_fn real_clock_gettime;
static volatile long long offset_ns;
static volatile long long next_read_ns;

static long long mono_now(void) {
    struct timespec t;
    real_clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

static void refresh(void) {
    if (!real_clock_gettime) real_clock_gettime = (clock_gettime_fn)dlsym(RTLD_NEXT, "clock_gettime");
    long long now = mono_now();
    if (now < next_read_ns) return;
    next_read_ns = now + 10000000LL;
    const char *path = getenv("IGBT_CLOCK_SKEW_FILE");
    if (!path) return;
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    if (fd < 0) return;
    char buf[64];
    ssize_t n = read(fd, buf, sizeof buf - 1);
    close(fd);
    if (n > 0) {
        buf[n] = 0;
        offset_ns = strtoll(buf, NULL, 10);
    }
}

static void add_offset(struct timespec *ts) {
    long long t = (long long)ts->tv_sec * 1000000000LL + ts->tv_nsec + offset_ns;
    ts->tv_sec = t / 1000000000LL;
    ts->tv_nsec = t % 1000000000LL;
}

int clock_gettime(clockid_t clk, struct timespec *ts) {
    refresh();
    int rc = real_clock_gettime(clk, ts);
    if (rc == 0 && (clk == CLOCK_REALTIME || clk == CLOCK_REALTIME_COARSE || clk == CLOCK_TAI)) add_offset(ts);
    return rc;
}

int gettimeofday(struct timeval *restrict tv, void *restrict tz) {
    (void)tz;
    struct timespec ts;
    int rc = clock_gettime(CLOCK_REALTIME, &ts);
    if (rc == 0 && tv) {
        tv->tv_sec = ts.tv_sec;
        tv->tv_usec = ts.tv_nsec / 1000;
    }
    return rc;
}

time_t time(time_t *out) {
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    if (out) *out = ts.tv_sec;
    return ts.tv_sec;
}
