/* A witness for stalls of the whole machine, run beside a real-time soak.
 *
 * One SCHED_FIFO thread per CPU, pinned, wakes every INTERVAL_US on an absolute
 * CLOCK_MONOTONIC deadline (cyclictest's measurement) and notes every wake later than
 * THRESHOLD_US with its time; thread 0 also reads the machine's steal time (/proc/stat,
 * the host taking this VM's CPUs) every 100 ms and notes each increase. A stall seen here
 * at the moment a frame was late is outside every process of the soak.
 *
 *   stall_witness SECONDS [INTERVAL_US [THRESHOLD_US]]  > witness.txt
 *
 * Output lines: "late CPU MONO_NS LATENCY_US", "steal MONO_NS DELTA_TICKS",
 * and at the end (or at SIGTERM / SIGINT) "summary CPU WAKES MAX_US P99_US".
 */
#define _GNU_SOURCE
#include <pthread.h>
#include <signal.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>
#include <unistd.h>

#define MAX_CPUS 64
#define HIST_US 100000

static long interval_us = 2000, threshold_us = 1000;
static double seconds;
static volatile sig_atomic_t stopping;

static void on_stop(int sig) {
    (void)sig;
    stopping = 1;
}
static pthread_mutex_t out_lock = PTHREAD_MUTEX_INITIALIZER;

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

static long long steal_ticks(void) {
    FILE *f = fopen("/proc/stat", "r");
    long long v[8] = {0};
    if (!f) return -1;
    if (fscanf(f, "cpu %lld %lld %lld %lld %lld %lld %lld %lld", &v[0], &v[1], &v[2], &v[3], &v[4], &v[5], &v[6], &v[7]) != 8)
        v[7] = -1;
    fclose(f);
    return v[7];
}

static void *witness(void *arg) {
    long cpu = (long)arg;
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(cpu, &set);
    pthread_setaffinity_np(pthread_self(), sizeof set, &set);
    static unsigned hist[MAX_CPUS][HIST_US / 10 + 1];
    long long wakes = 0, max_us = 0, last_steal = cpu == 0 ? steal_ticks() : 0;
    long long start = now_ns(), end = start + (long long)(seconds * 1e9);
    struct timespec next;
    clock_gettime(CLOCK_MONOTONIC, &next);
    while (1) {
        next.tv_nsec += interval_us * 1000;
        while (next.tv_nsec >= 1000000000L) {
            next.tv_nsec -= 1000000000L;
            next.tv_sec++;
        }
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
        long long t = now_ns(), due = (long long)next.tv_sec * 1000000000LL + next.tv_nsec;
        long long lat_us = (t - due) / 1000;
        wakes++;
        if (lat_us > max_us) max_us = lat_us;
        hist[cpu][lat_us < HIST_US ? lat_us / 10 : HIST_US / 10]++;
        if (lat_us >= threshold_us) {
            pthread_mutex_lock(&out_lock);
            printf("late %ld %lld %lld\n", cpu, due, lat_us);
            fflush(stdout);
            pthread_mutex_unlock(&out_lock);
        }
        if (cpu == 0 && wakes % (100000 / interval_us) == 0) {
            long long s = steal_ticks();
            if (s > last_steal && last_steal >= 0) {
                pthread_mutex_lock(&out_lock);
                printf("steal %lld %lld\n", t, s - last_steal);
                fflush(stdout);
                pthread_mutex_unlock(&out_lock);
            }
            last_steal = s;
        }
        if (t >= end || stopping) break;
    }
    long long below = 0, p99 = 0;
    for (long k = 0; k <= HIST_US / 10; k++) {
        below += hist[cpu][k];
        if (below * 100 >= wakes * 99) {
            p99 = k * 10;
            break;
        }
    }
    pthread_mutex_lock(&out_lock);
    printf("summary %ld %lld %lld %lld\n", cpu, wakes, max_us, p99);
    fflush(stdout);
    pthread_mutex_unlock(&out_lock);
    return NULL;
}

int main(int argc, char **argv) {
    if (argc < 2) {
        fprintf(stderr, "usage: %s SECONDS [INTERVAL_US [THRESHOLD_US]]\n", argv[0]);
        return 2;
    }
    seconds = atof(argv[1]);
    if (argc > 2) interval_us = atol(argv[2]);
    if (argc > 3) threshold_us = atol(argv[3]);
    if (seconds <= 0 || interval_us < 100 || interval_us > 100000 || threshold_us < 1) {
        fprintf(stderr, "%s: SECONDS > 0, INTERVAL_US 100..100000, THRESHOLD_US >= 1\n", argv[0]);
        return 2;
    }
    signal(SIGTERM, on_stop);
    signal(SIGINT, on_stop);
    long ncpu = sysconf(_SC_NPROCESSORS_ONLN);
    if (ncpu > MAX_CPUS) ncpu = MAX_CPUS;
    if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) perror("mlockall");
    pthread_t th[MAX_CPUS];
    for (long c = 0; c < ncpu; c++) {
        pthread_attr_t a;
        struct sched_param p = {.sched_priority = 95};
        pthread_attr_init(&a);
        pthread_attr_setinheritsched(&a, PTHREAD_EXPLICIT_SCHED);
        pthread_attr_setschedpolicy(&a, SCHED_FIFO);
        pthread_attr_setschedparam(&a, &p);
        if (pthread_create(&th[c], &a, witness, (void *)c) != 0) {
            pthread_attr_setinheritsched(&a, PTHREAD_INHERIT_SCHED);  /* no SCHED_FIFO here: still a witness */
            pthread_create(&th[c], &a, witness, (void *)c);
        }
    }
    for (long c = 0; c < ncpu; c++) pthread_join(th[c], NULL);
    return 0;
}
