/* faulty_fmu.c -- a minimal FMI 2.0 co-simulation FMU that misbehaves on request (test corpus).
 *
 * Plant: x(t+1) = a x(t) + u(t) + tau(t), y = x, x(0) = 0, h = 1.  Inputs u (vr 0), tau (vr 1),
 * output y (vr 2), parameters a (vr 3), fault (vr 4), fault_step (vr 5), fault_after (vr 6),
 * fault_seconds (vr 7).  It supports get/set FMU state, so a master restarts trials by snapshot.
 *
 * The fault fires in doStep at step index fault_step, the (fault_after + 1)-th time that step is
 * reached in this process (a counter outside the FMU state, so it counts across trials and
 * identification trials alike); fault_step = -1 fires in fmi2ExitInitializationMode instead.
 * Compiled with -DFAULT_AT_INSTANTIATE=<code> the fault fires in fmi2Instantiate.
 */
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2Functions.h"

enum {
    F_NONE = 0, F_SEGFAULT = 1, F_ABORT = 2, F_EXIT0 = 3, F_EXIT3 = 4, F_HANG = 5, F_LEAK = 6,
    F_ERROR = 7, F_NAN = 8, F_FATAL = 9, F_STACK = 10, F_SIGKILL = 11, F_CHATTY = 12, F_CLOSE_FDS = 13,
    F_GARBAGE = 14, F_SLOW = 15, F_WARNING = 16, F_SPIN = 17, F_INF = 18, F_DISCARD = 19, F_CONTROL = 20
};

typedef struct {
    double x, time, a, fault, fault_step, fault_after, fault_seconds;
    int step;
} State;

typedef struct {
    State s;
    fmi2CallbackFunctions cb;
} Instance;

static long hits = 0;  /* process-wide: how often the fault step was reached */

static void say(Instance *c, fmi2Status status, const char *message) {
    if (c->cb.logger) c->cb.logger(c->cb.componentEnvironment, "faulty", status, "logAll", "%s", message);
}

static int recurse(int depth) {
    volatile char pad[4096];
    pad[0] = (char)depth;
    return recurse(depth + 1) + pad[0];
}

/* returns fmi2OK to go on, anything else to return from the caller */
static fmi2Status misbehave(Instance *c, int code) {
    char text[200];
    snprintf(text, sizeof text, "injected fault %d at step %d", code, c->s.step);
    switch (code) {
    case F_SEGFAULT: say(c, fmi2OK, "about to dereference NULL"); *(volatile int *)0 = 1; break;
    case F_ABORT: say(c, fmi2OK, "about to abort"); abort();
    case F_EXIT0: say(c, fmi2OK, "about to exit(0)"); exit(0);
    case F_EXIT3: say(c, fmi2OK, "about to exit(3)"); exit(3);
    case F_HANG: say(c, fmi2OK, "about to hang"); for (;;) sleep(1);
    case F_SPIN: say(c, fmi2OK, "about to spin"); for (volatile long i = 0;; i++) {}
    case F_LEAK: {
        void *p = malloc(64u << 20);  /* never freed, touched so it is resident */
        if (p) memset(p, 1, 64u << 20);
        return fmi2OK;
    }
    case F_ERROR: say(c, fmi2Error, text); return fmi2Error;
    case F_FATAL: say(c, fmi2Fatal, text); return fmi2Fatal;
    case F_DISCARD: say(c, fmi2Discard, text); return fmi2Discard;
    case F_CONTROL:  /* a log line with terminal colours and other control characters XML forbids */
        say(c, fmi2Error, "\x1b[31mstate diverged\x1b[0m \x01\x02\x0b\x0c end of log");
        return fmi2Error;
    case F_WARNING: say(c, fmi2Warning, text); return fmi2Warning;
    case F_STACK: return recurse(0) ? fmi2OK : fmi2Error;
    case F_SIGKILL: kill(getpid(), SIGKILL); break;
    case F_CHATTY: {
        static char line[1001];
        memset(line, 'z', 1000);
        for (int i = 0; i < 200; i++) { puts(line); fputs(line, stderr); }
        fflush(stdout);
        return fmi2OK;
    }
    case F_CLOSE_FDS: for (int fd = 3; fd < 1024; fd++) close(fd); return fmi2OK;
    case F_GARBAGE:
        for (int fd = 3; fd < 64; fd++) if (write(fd, "garbage!", 8) < 0) continue;
        return fmi2OK;
    case F_SLOW: usleep((useconds_t)(c->s.fault_seconds * 1e6)); return fmi2OK;
    default: break;
    }
    return fmi2OK;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)c; (void)on; (void)n; (void)cat; return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean logging) {
    Instance *c;
    (void)name; (void)type; (void)guid; (void)resources; (void)visible; (void)logging;
    if (!functions) return NULL;
    c = (Instance *)calloc(1, sizeof(Instance));
    if (!c) return NULL;
    c->cb = *functions;
    c->s.a = 0.5;
    c->s.fault_step = -2;
#ifdef FAULT_AT_INSTANTIATE
    if (FAULT_AT_INSTANTIATE == F_ERROR) { say(c, fmi2Error, "injected: refusing to instantiate"); free(c); return NULL; }
    misbehave(c, FAULT_AT_INSTANTIATE);
#endif
    return c;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real start, fmi2Boolean sd,
                               fmi2Real stop) {
    (void)td; (void)tol; (void)sd; (void)stop;
    ((Instance *)c)->s.time = start;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *i = (Instance *)c;
    if (i->s.fault_step == -1 && hits++ >= (long)i->s.fault_after) return misbehave(i, (int)i->s.fault);
    return fmi2OK;
}
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) {
    Instance *i = (Instance *)c;
    i->s.x = 0; i->s.time = 0; i->s.step = 0;
    return fmi2OK;
}

static double *ref(Instance *c, fmi2ValueReference vr) {
    switch (vr) {
    case 2: return &c->s.x;
    case 3: return &c->s.a;
    case 4: return &c->s.fault;
    case 5: return &c->s.fault_step;
    case 6: return &c->s.fault_after;
    case 7: return &c->s.fault_seconds;
    default: return NULL;
    }
}

static double inputs[2];

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    for (size_t k = 0; k < n; k++) {
        double *p = vr[k] < 2 ? &inputs[vr[k]] : ref((Instance *)c, vr[k]);
        if (!p) return fmi2Error;
        value[k] = *p;
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real value[]) {
    for (size_t k = 0; k < n; k++) {
        double *p = vr[k] < 2 ? &inputs[vr[k]] : ref((Instance *)c, vr[k]);
        if (!p || vr[k] == 2) return fmi2Error;
        *p = value[k];
    }
    return fmi2OK;
}
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    State *s = (State *)malloc(sizeof(State));
    if (!s) return fmi2Error;
    *s = ((Instance *)c)->s;
    *state = s;
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    Instance *i = (Instance *)c;
    State *s = (State *)state;
    /* restore the dynamic state only: the fault parameters stay as set */
    i->s.x = s->x; i->s.time = s->time; i->s.step = s->step;
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c; free(*state); *state = NULL; return fmi2OK;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size) {
    (void)c; (void)s; (void)size; return fmi2Error;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size) {
    (void)c; (void)s; (void)b; (void)size; return fmi2Error;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s) {
    (void)c; (void)s; (void)b; (void)size; return fmi2Error;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                        fmi2Real dz[]) {
    (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz; return fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)value; return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)c; (void)vr; (void)n; (void)order; (void)value; return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Instance *i = (Instance *)c;
    fmi2Status status = fmi2OK;
    (void)t; (void)noSetPrior;
    if (i->s.step == (int)i->s.fault_step && hits++ >= (long)i->s.fault_after) {
        status = misbehave(i, (int)i->s.fault);
        if (status != fmi2OK && status != fmi2Warning) return status;
    } else if (i->s.fault == F_LEAK && hits > (long)i->s.fault_after && i->s.fault_step >= 0) {
        misbehave(i, F_LEAK);  /* once started, the leak goes on every step */
    }
    i->s.x = i->s.a * i->s.x + inputs[0] + inputs[1];
    if (i->s.step == (int)i->s.fault_step && hits > (long)i->s.fault_after) {
        if (i->s.fault == F_NAN) i->s.x = NAN;
        if (i->s.fault == F_INF) i->s.x = INFINITY;
    }
    i->s.time += h;
    i->s.step++;
    return status;
}
fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) {
    (void)c; (void)s; (void)v; return fmi2Error;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    (void)c; (void)s; (void)v; return fmi2Error;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) {
    (void)c; (void)s; (void)v; return fmi2Error;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    (void)c; (void)s; (void)v; return fmi2Error;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) {
    (void)c; (void)s; (void)v; return fmi2Error;
}
