/* fmi3_array_plant.c -- FMI 3.0 co-simulation: a discrete-time linear plant with array variables.
 *
 *   x(t+1) = A x(t) + B u(t),  y(t) = C x(t),  x(0) = x0
 *
 * u[2] (input array) and y[2] (output array); the array parameters A [nx, nx], B [nx, 2], C [2, nx]
 * and x0 [nx] are sized by the structural parameter nx (1..NX_MAX), which is set in configuration
 * mode.  One more parameter of every other FMI 3 type (Float32, Int8..UInt64, Boolean, String,
 * Binary, Enumeration) can be set and read back; they do not enter the dynamics.
 * Arrays are row-major.  The generated "array_model.h" defines MODEL_TOKEN, NX_MAX, NX_START, the
 * start values and SAMPLE_TIME.  Built without FMI3_FUNCTION_PREFIX (plain fmi3* names). */
#include <math.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "array_model.h"

#define NU 2
#define NY 2
enum { VR_TIME, VR_NX, VR_A, VR_B, VR_C, VR_X0, VR_U, VR_Y, VR_X, VR_F32, VR_I8, VR_U8, VR_I16, VR_U16, VR_I32,
       VR_U32, VR_I64, VR_U64, VR_FLAG, VR_LABEL, VR_BLOB, VR_MODE, N_VR };
enum { MODE_INSTANTIATED, MODE_CONFIGURATION, MODE_INITIALIZATION, MODE_STEP, MODE_TERMINATED };

typedef struct {
    size_t nx;
    double A[NX_MAX * NX_MAX], B[NX_MAX * NU], C[NY * NX_MAX], x0[NX_MAX], x[NX_MAX], u[NU];
    double time, start_time;
    long long n_steps;
    int mode;
    float f32;
    int8_t i8; uint8_t u8; int16_t i16; uint16_t u16; int32_t i32; uint32_t u32; int64_t i64; uint64_t u64;
    bool flag;
    char label[128];
    uint8_t blob[64];
    size_t blob_size;
    int64_t mode_enum;
} Data;

typedef struct {
    Data d;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log_message;
} Instance;

static void logf3(Instance *c, fmi3Status status, const char *fmt, ...) {
    char buffer[512];
    va_list args;
    if (!c->log_message) return;
    va_start(args, fmt);
    vsnprintf(buffer, sizeof buffer, fmt, args);
    va_end(args);
    c->log_message(c->env, status, status == fmi3Error ? "logStatusError" : "logAll", buffer);
}

static fmi3Status unsupported(fmi3Instance c, const char *what) {
    logf3((Instance *)c, fmi3Error, "%s is not supported by this FMU", what);
    return fmi3Error;
}

#include "fmi3_unsupported.h"

/* Start values for a given nx: the generated block where it fits, zeros elsewhere. */
static void size_arrays(Data *d, size_t nx) {
    size_t i, j;
    d->nx = nx;
    memset(d->A, 0, sizeof d->A); memset(d->B, 0, sizeof d->B); memset(d->C, 0, sizeof d->C);
    memset(d->x0, 0, sizeof d->x0); memset(d->x, 0, sizeof d->x);
    for (i = 0; i < nx && i < NX_START; i++) {
        for (j = 0; j < nx && j < NX_START; j++) d->A[i * nx + j] = A_START[i * NX_START + j];
        for (j = 0; j < NU; j++) d->B[i * NU + j] = B_START[i * NU + j];
        d->x0[i] = X0_START[i];
    }
    for (i = 0; i < NY; i++)
        for (j = 0; j < nx && j < NX_START; j++) d->C[i * nx + j] = C_START[i * NX_START + j];
}

static void defaults(Data *d) {
    memset(d, 0, sizeof *d);
    size_arrays(d, NX_START);
    d->f32 = 0.5f; d->i8 = -3; d->u8 = 200; d->i16 = -300; d->u16 = 60000; d->i32 = -70000; d->u32 = 4000000000u;
    d->i64 = -5000000000LL; d->u64 = 18000000000000000000ULL; d->flag = true;
    strcpy(d->label, "array plant");
    d->blob[0] = 0x00; d->blob[1] = 0xff; d->blob_size = 2;
    d->mode_enum = 1;
    d->mode = MODE_INSTANTIATED;
}

/* Number of values of a Float64 variable. */
static size_t f64_size(const Data *d, fmi3ValueReference vr) {
    switch (vr) {
    case VR_TIME: return 1;
    case VR_A: return d->nx * d->nx;
    case VR_B: return d->nx * NU;
    case VR_C: return NY * d->nx;
    case VR_X0: case VR_X: return d->nx;
    case VR_U: return NU;
    case VR_Y: return NY;
    default: return 0;
    }
}

static double *f64_storage(Data *d, fmi3ValueReference vr) {
    switch (vr) {
    case VR_A: return d->A;
    case VR_B: return d->B;
    case VR_C: return d->C;
    case VR_X0: return d->x0;
    case VR_X: return d->x;
    case VR_U: return d->u;
    default: return NULL;
    }
}

const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean loggingOn, size_t n, const fmi3String categories[]) {
    (void)c; (void)loggingOn; (void)n; (void)categories;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String token, fmi3String resourcePath,
                                          fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage) {
    (void)instanceName; (void)token; (void)resourcePath; (void)visible; (void)loggingOn;
    if (logMessage) logMessage(env, fmi3Error, "logStatusError", "Model Exchange is not supported");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String token, fmi3String resourcePath,
                                         fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    Instance *c;
    (void)instanceName; (void)resourcePath; (void)visible; (void)loggingOn; (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables; (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
    if (!token || strcmp(token, MODEL_TOKEN) != 0 || eventModeUsed) {
        if (logMessage) logMessage(env, fmi3Error, "logStatusError", "wrong instantiation token or event mode");
        return NULL;
    }
    c = (Instance *)calloc(1, sizeof(Instance));
    if (!c) return NULL;
    c->env = env;
    c->log_message = logMessage;
    defaults(&c->d);
    return c;
}

void fmi3FreeInstance(fmi3Instance c) { free(c); }

fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) {
    Instance *inst = (Instance *)c;
    if (inst->d.mode != MODE_INSTANTIATED) return unsupported(c, "fmi3EnterConfigurationMode after initialization");
    inst->d.mode = MODE_CONFIGURATION;
    return fmi3OK;
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) {
    Instance *inst = (Instance *)c;
    if (inst->d.mode != MODE_CONFIGURATION) return unsupported(c, "fmi3ExitConfigurationMode outside it");
    inst->d.mode = MODE_INSTANTIATED;
    return fmi3OK;
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    Instance *inst = (Instance *)c;
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    inst->d.start_time = startTime;
    inst->d.mode = MODE_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    Data *d = &((Instance *)c)->d;
    memcpy(d->x, d->x0, sizeof d->x);
    d->time = d->start_time;
    d->n_steps = 0;
    d->mode = MODE_STEP;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance c) { ((Instance *)c)->d.mode = MODE_TERMINATED; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) { defaults(&((Instance *)c)->d); return fmi3OK; }

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues) {
    Data *d = &((Instance *)c)->d;
    size_t i, k = 0, j, m;
    for (i = 0; i < nvr; i++) {
        m = f64_size(d, vr[i]);
        if (m == 0 || k + m > nValues) {
            logf3((Instance *)c, fmi3Error, "fmi3GetFloat64: bad value reference %u or too few values", vr[i]);
            return fmi3Error;
        }
        if (vr[i] == VR_TIME) values[k] = d->time;
        else if (vr[i] == VR_Y) {
            for (j = 0; j < NY; j++) {
                double s = 0.0;
                size_t l;
                for (l = 0; l < d->nx; l++) s += d->C[j * d->nx + l] * d->x[l];
                values[k + j] = s;
            }
        } else memcpy(values + k, f64_storage(d, vr[i]), m * sizeof(double));
        k += m;
    }
    return k == nValues ? fmi3OK : unsupported(c, "fmi3GetFloat64 with more values than the variables hold");
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 values[],
                          size_t nValues) {
    Instance *inst = (Instance *)c;
    Data *d = &inst->d;
    size_t i, k = 0, m;
    const int configurable = d->mode == MODE_INSTANTIATED || d->mode == MODE_INITIALIZATION;
    for (i = 0; i < nvr; i++) {
        if (vr[i] != VR_U && !(configurable && (vr[i] == VR_A || vr[i] == VR_B || vr[i] == VR_C || vr[i] == VR_X0))) {
            logf3(inst, fmi3Error, "fmi3SetFloat64: value reference %u cannot be set now", vr[i]);
            return fmi3Error;
        }
        m = f64_size(d, vr[i]);
        if (k + m > nValues) {
            logf3(inst, fmi3Error, "fmi3SetFloat64: %u values for %u value references, expected more",
                  (unsigned)nValues, (unsigned)nvr);
            return fmi3Error;
        }
        memcpy(f64_storage(d, vr[i]), values + k, m * sizeof(double));
        k += m;
    }
    if (k != nValues) {
        logf3(inst, fmi3Error, "fmi3SetFloat64: %u values given, the variables hold %u", (unsigned)nValues,
              (unsigned)k);
        return fmi3Error;
    }
    return fmi3OK;
}

/* One scalar parameter per type: Get/Set check the value reference and copy. */
#define SCALAR_ACCESS(TYPE, NAME, VR, FIELD)                                                                  \
    fmi3Status fmi3Get##NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, TYPE values[],       \
                             size_t nValues) {                                                               \
        size_t i;                                                                                            \
        if (nValues != nvr) return unsupported(c, "fmi3Get" #NAME " of arrays");                             \
        for (i = 0; i < nvr; i++) {                                                                          \
            if (vr[i] != VR) return unsupported(c, "fmi3Get" #NAME " of this value reference");              \
            values[i] = ((Instance *)c)->d.FIELD;                                                            \
        }                                                                                                    \
        return fmi3OK;                                                                                       \
    }                                                                                                        \
    fmi3Status fmi3Set##NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const TYPE values[], \
                             size_t nValues) {                                                               \
        size_t i;                                                                                            \
        if (nValues != nvr) return unsupported(c, "fmi3Set" #NAME " of arrays");                             \
        for (i = 0; i < nvr; i++) {                                                                          \
            if (vr[i] != VR) return unsupported(c, "fmi3Set" #NAME " of this value reference");              \
            ((Instance *)c)->d.FIELD = values[i];                                                            \
        }                                                                                                    \
        return fmi3OK;                                                                                       \
    }
SCALAR_ACCESS(fmi3Float32, Float32, VR_F32, f32)
SCALAR_ACCESS(fmi3Int8, Int8, VR_I8, i8)
SCALAR_ACCESS(fmi3UInt8, UInt8, VR_U8, u8)
SCALAR_ACCESS(fmi3Int16, Int16, VR_I16, i16)
SCALAR_ACCESS(fmi3UInt16, UInt16, VR_U16, u16)
SCALAR_ACCESS(fmi3Int32, Int32, VR_I32, i32)
SCALAR_ACCESS(fmi3UInt32, UInt32, VR_U32, u32)
SCALAR_ACCESS(fmi3Boolean, Boolean, VR_FLAG, flag)

fmi3Status fmi3GetInt64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Int64 values[],
                        size_t nValues) {
    size_t i;
    if (nValues != nvr) return unsupported(c, "fmi3GetInt64 of arrays");
    for (i = 0; i < nvr; i++) {
        if (vr[i] == VR_I64) values[i] = ((Instance *)c)->d.i64;
        else if (vr[i] == VR_MODE) values[i] = ((Instance *)c)->d.mode_enum;
        else return unsupported(c, "fmi3GetInt64 of this value reference");
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Int64 values[],
                        size_t nValues) {
    size_t i;
    if (nValues != nvr) return unsupported(c, "fmi3SetInt64 of arrays");
    for (i = 0; i < nvr; i++) {
        if (vr[i] == VR_I64) ((Instance *)c)->d.i64 = values[i];
        else if (vr[i] == VR_MODE && values[i] >= 0 && values[i] <= 2) ((Instance *)c)->d.mode_enum = values[i];
        else return unsupported(c, "fmi3SetInt64 of this value reference or enumeration value");
    }
    return fmi3OK;
}

fmi3Status fmi3GetUInt64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 values[],
                         size_t nValues) {
    size_t i;
    if (nValues != nvr) return unsupported(c, "fmi3GetUInt64 of arrays");
    for (i = 0; i < nvr; i++) {
        if (vr[i] == VR_U64) values[i] = ((Instance *)c)->d.u64;
        else if (vr[i] == VR_NX) values[i] = ((Instance *)c)->d.nx;
        else return unsupported(c, "fmi3GetUInt64 of this value reference");
    }
    return fmi3OK;
}

fmi3Status fmi3SetUInt64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 values[],
                         size_t nValues) {
    Instance *inst = (Instance *)c;
    size_t i;
    if (nValues != nvr) return unsupported(c, "fmi3SetUInt64 of arrays");
    for (i = 0; i < nvr; i++) {
        if (vr[i] == VR_U64) inst->d.u64 = values[i];
        else if (vr[i] == VR_NX) {
            if (inst->d.mode != MODE_CONFIGURATION) {
                logf3(inst, fmi3Error, "nx is a structural parameter: set it in configuration mode");
                return fmi3Error;
            }
            if (values[i] < 1 || values[i] > NX_MAX) {
                logf3(inst, fmi3Error, "nx must be 1..%d, got %llu", NX_MAX, (unsigned long long)values[i]);
                return fmi3Error;
            }
            size_arrays(&inst->d, (size_t)values[i]);
        } else return unsupported(c, "fmi3SetUInt64 of this value reference");
    }
    return fmi3OK;
}

fmi3Status fmi3GetString(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3String values[],
                         size_t nValues) {
    size_t i;
    if (nValues != nvr) return unsupported(c, "fmi3GetString of arrays");
    for (i = 0; i < nvr; i++) {
        if (vr[i] != VR_LABEL) return unsupported(c, "fmi3GetString of this value reference");
        values[i] = ((Instance *)c)->d.label;
    }
    return fmi3OK;
}

fmi3Status fmi3SetString(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3String values[],
                         size_t nValues) {
    Data *d = &((Instance *)c)->d;
    size_t i;
    if (nValues != nvr) return unsupported(c, "fmi3SetString of arrays");
    for (i = 0; i < nvr; i++) {
        if (vr[i] != VR_LABEL || !values[i] || strlen(values[i]) >= sizeof d->label)
            return unsupported(c, "fmi3SetString of this value reference or length");
        strcpy(d->label, values[i]);
    }
    return fmi3OK;
}

fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues) {
    size_t i;
    if (nValues != nvr) return unsupported(c, "fmi3GetBinary of arrays");
    for (i = 0; i < nvr; i++) {
        if (vr[i] != VR_BLOB) return unsupported(c, "fmi3GetBinary of this value reference");
        values[i] = ((Instance *)c)->d.blob;
        valueSizes[i] = ((Instance *)c)->d.blob_size;
    }
    return fmi3OK;
}

fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    Data *d = &((Instance *)c)->d;
    size_t i;
    if (nValues != nvr) return unsupported(c, "fmi3SetBinary of arrays");
    for (i = 0; i < nvr; i++) {
        if (vr[i] != VR_BLOB || valueSizes[i] > sizeof d->blob)
            return unsupported(c, "fmi3SetBinary of this value reference or size");
        memcpy(d->blob, values[i], valueSizes[i]);
        d->blob_size = valueSizes[i];
    }
    return fmi3OK;
}

fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *state) {
    Data *copy = *state ? (Data *)*state : (Data *)malloc(sizeof(Data));
    if (!copy) return fmi3Error;
    *copy = ((Instance *)c)->d;
    *state = copy;
    return fmi3OK;
}
fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState state) {
    if (!state) return unsupported(c, "fmi3SetFMUState with a NULL state");
    ((Instance *)c)->d = *(Data *)state;
    return fmi3OK;
}
fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *state) {
    (void)c;
    if (state && *state) { free(*state); *state = NULL; }
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Instance *inst = (Instance *)c;
    Data *d = &inst->d;
    double next[NX_MAX];
    size_t i, j;
    (void)currentCommunicationPoint; (void)noSetFMUStatePriorToCurrentPoint;
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    if (d->mode != MODE_STEP) return unsupported(c, "fmi3DoStep before initialization finished");
    if (fabs(communicationStepSize - SAMPLE_TIME) > 1e-9 * SAMPLE_TIME) {
        logf3(inst, fmi3Error, "doStep: communication step size %.17g is not the sample time %.17g",
              communicationStepSize, SAMPLE_TIME);
        return fmi3Error;
    }
    for (i = 0; i < d->nx; i++) {
        double s = 0.0;
        for (j = 0; j < d->nx; j++) s += d->A[i * d->nx + j] * d->x[j];
        for (j = 0; j < NU; j++) s += d->B[i * NU + j] * d->u[j];
        next[i] = s;
    }
    memcpy(d->x, next, d->nx * sizeof(double));
    d->n_steps++;
    d->time = d->start_time + (double)d->n_steps * SAMPLE_TIME;
    *lastSuccessfulTime = d->time;
    return fmi3OK;
}
