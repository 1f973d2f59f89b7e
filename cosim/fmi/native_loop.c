/* native_loop.c -- whole co-simulation trials through the function pointers of an FMU that fmpy loaded.
 *
 * smcilc_trial_fmi2 / smcilc_trial_fmi3: for t = 0..n-1 set the inputs (row t of `inputs`, n_in values),
 * doStep(times[t], h) and get the outputs (row t of `outputs`, n_out values), checking every status; with
 * `at_start` the outputs of step t are read before its doStep (the sample at the start of the step).
 * A Warning is reported through `warn(call, t)` and the trial goes on; any other non-OK status stops
 * the trial: the function returns it and stores the sample in *fail_sample and the call in *fail_call
 * (0 set inputs, 1 doStep, 2 get outputs).  Returns 0 when every call returned OK (or Warning).
 *
 * smcilc_bare_fmi2 / smcilc_bare_fmi3: the same calls with no status check at all -- the benchmark's
 * floor for this FMU, not used to run campaigns.
 *
 * The communication times come from the caller, so both trial loops of the adapter (this one and the
 * ctypes fallback) pass the FMU identical arguments.
 */
#include <stdbool.h>
#include <stddef.h>

#if defined(_WIN32)
#define SMCILC_EXPORT __declspec(dllexport)
#else
#define SMCILC_EXPORT __attribute__((visibility("default")))
#endif

typedef unsigned int vr_t;
typedef int (*fmi2_set_real)(void *, const vr_t *, size_t, const double *);
typedef int (*fmi2_do_step)(void *, double, double, int);
typedef int (*fmi2_get_real)(void *, const vr_t *, size_t, double *);
typedef int (*fmi3_set_float64)(void *, const vr_t *, size_t, const double *, size_t);
typedef int (*fmi3_do_step)(void *, double, double, bool, bool *, bool *, bool *, double *);
typedef int (*fmi3_get_float64)(void *, const vr_t *, size_t, double *, size_t);
typedef void (*warning_callback)(int call, size_t sample);

enum { CALL_SET = 0, CALL_STEP = 1, CALL_GET = 2 };
enum { STATUS_OK = 0, STATUS_WARNING = 1 };

/* 1 when the trial must stop at this status (recorded), 0 to go on (a warning is reported first). */
static int stop_at(int status, int call, size_t t, warning_callback warn, size_t *fail_sample, int *fail_call) {
    if (status == STATUS_OK) return 0;
    if (status == STATUS_WARNING) {
        if (warn) warn(call, t);
        return 0;
    }
    *fail_sample = t;
    *fail_call = call;
    return 1;
}

SMCILC_EXPORT int smcilc_trial_fmi2(void *instance, void *set_fn, void *step_fn, void *get_fn,
                                    const vr_t *in_vr, size_t n_in, const vr_t *out_vr, size_t n_out,
                                    const double *inputs, const double *times, double h, int no_rollback,
                                    int at_start, double *outputs, size_t n, warning_callback warn,
                                    size_t *fail_sample, int *fail_call) {
    fmi2_set_real set = (fmi2_set_real)set_fn;
    fmi2_do_step step = (fmi2_do_step)step_fn;
    fmi2_get_real get = (fmi2_get_real)get_fn;
    size_t t;
    int status;
    for (t = 0; t < n; t++) {
        status = set(instance, in_vr, n_in, inputs + t * n_in);
        if (stop_at(status, CALL_SET, t, warn, fail_sample, fail_call)) return status;
        if (at_start) {
            status = get(instance, out_vr, n_out, outputs + t * n_out);
            if (stop_at(status, CALL_GET, t, warn, fail_sample, fail_call)) return status;
        }
        status = step(instance, times[t], h, no_rollback);
        if (stop_at(status, CALL_STEP, t, warn, fail_sample, fail_call)) return status;
        if (!at_start) {
            status = get(instance, out_vr, n_out, outputs + t * n_out);
            if (stop_at(status, CALL_GET, t, warn, fail_sample, fail_call)) return status;
        }
    }
    return STATUS_OK;
}

SMCILC_EXPORT int smcilc_trial_fmi3(void *instance, void *set_fn, void *step_fn, void *get_fn,
                                    const vr_t *in_vr, size_t n_in, const vr_t *out_vr, size_t n_out,
                                    const double *inputs, const double *times, double h, int no_rollback,
                                    int at_start, double *outputs, size_t n, warning_callback warn,
                                    size_t *fail_sample, int *fail_call) {
    fmi3_set_float64 set = (fmi3_set_float64)set_fn;
    fmi3_do_step step = (fmi3_do_step)step_fn;
    fmi3_get_float64 get = (fmi3_get_float64)get_fn;
    bool event = false, terminate = false, early = false;
    double last = 0.0;
    size_t t;
    int status;
    for (t = 0; t < n; t++) {
        status = set(instance, in_vr, n_in, inputs + t * n_in, n_in);
        if (stop_at(status, CALL_SET, t, warn, fail_sample, fail_call)) return status;
        if (at_start) {
            status = get(instance, out_vr, n_out, outputs + t * n_out, n_out);
            if (stop_at(status, CALL_GET, t, warn, fail_sample, fail_call)) return status;
        }
        status = step(instance, times[t], h, no_rollback != 0, &event, &terminate, &early, &last);
        if (stop_at(status, CALL_STEP, t, warn, fail_sample, fail_call)) return status;
        if (!at_start) {
            status = get(instance, out_vr, n_out, outputs + t * n_out, n_out);
            if (stop_at(status, CALL_GET, t, warn, fail_sample, fail_call)) return status;
        }
    }
    return STATUS_OK;
}

SMCILC_EXPORT void smcilc_bare_fmi2(void *instance, void *set_fn, void *step_fn, void *get_fn,
                                    const vr_t *in_vr, size_t n_in, const vr_t *out_vr, size_t n_out,
                                    const double *inputs, const double *times, double h, int no_rollback,
                                    double *outputs, size_t n) {
    fmi2_set_real set = (fmi2_set_real)set_fn;
    fmi2_do_step step = (fmi2_do_step)step_fn;
    fmi2_get_real get = (fmi2_get_real)get_fn;
    size_t t;
    for (t = 0; t < n; t++) {
        set(instance, in_vr, n_in, inputs + t * n_in);
        step(instance, times[t], h, no_rollback);
        get(instance, out_vr, n_out, outputs + t * n_out);
    }
}

SMCILC_EXPORT void smcilc_bare_fmi3(void *instance, void *set_fn, void *step_fn, void *get_fn,
                                    const vr_t *in_vr, size_t n_in, const vr_t *out_vr, size_t n_out,
                                    const double *inputs, const double *times, double h, int no_rollback,
                                    double *outputs, size_t n) {
    fmi3_set_float64 set = (fmi3_set_float64)set_fn;
    fmi3_do_step step = (fmi3_do_step)step_fn;
    fmi3_get_float64 get = (fmi3_get_float64)get_fn;
    bool event = false, terminate = false, early = false;
    double last = 0.0;
    size_t t;
    for (t = 0; t < n; t++) {
        set(instance, in_vr, n_in, inputs + t * n_in, n_in);
        step(instance, times[t], h, no_rollback != 0, &event, &terminate, &early, &last);
        get(instance, out_vr, n_out, outputs + t * n_out, n_out);
    }
}
