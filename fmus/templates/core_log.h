/* core_log.h -- what the cores of this project's FMUs share: modes, statuses and the logger.
 *
 * Included by plant_core.h and feedforward_core.h (which set CORE_LOG_CHARS for longer messages). */
#include <stdarg.h>
#include <stdio.h>

#ifndef CORE_LOG_CHARS
#define CORE_LOG_CHARS 512
#endif

enum { MODE_INSTANTIATED, MODE_INITIALIZATION, MODE_STEP, MODE_TERMINATED };
enum { CORE_OK = 0, CORE_WARNING = 1, CORE_ERROR = 3 };

typedef void (*core_logger)(void *instance, int status, const char *message);

static void core_log(core_logger log, void *instance, int status, const char *fmt, ...) {
    char buffer[CORE_LOG_CHARS];
    va_list args;
    if (!log) return;
    va_start(args, fmt);
    vsnprintf(buffer, sizeof buffer, fmt, args);
    va_end(args);
    log(instance, status, buffer);
}
