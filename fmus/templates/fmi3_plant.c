/* fmi3_plant.c -- FMI 3.0 co-simulation interface around plant_core.h; with MODEL_EXCHANGE
 * (model exchange variants of continuous plants, defined in model.h) a model exchange one.
 * Built without FMI3_FUNCTION_PREFIX so the shared library exports the plain
 * fmi3* names that importers look up. */
#include "fmi3Functions.h"
#include "plant_core.h"

typedef struct {
    PlantData d;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log_message;
    int logging_on;
} Instance;

static void log_fmi3(void *instance, int status, const char *message) {
    Instance *c = (Instance *)instance;
    if (c->log_message)
        c->log_message(c->env, (fmi3Status)status,
                       status == CORE_ERROR ? "logStatusError" : "logAll", message);
}

static fmi3Status unsupported(fmi3Instance c, const char *what) {
    core_log(log_fmi3, c, CORE_ERROR, "%s is not supported by this FMU", what);
    return fmi3Error;
}

#include "fmi3_unsupported.h"

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    (void)nCategories; (void)categories;
    ((Instance *)c)->logging_on = loggingOn;
    return fmi3OK;
}

static Instance *new_instance(fmi3String token, fmi3String resourcePath, fmi3Boolean loggingOn,
                              fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage) {
    Instance *c;
    if (!token || strcmp(token, MODEL_TOKEN) != 0) {
        if (logMessage) logMessage(env, fmi3Error, "logStatusError", "wrong instantiation token");
        return NULL;
    }
    c = (Instance *)calloc(1, sizeof(Instance));
    if (!c) return NULL;
    c->env = env;
    c->log_message = logMessage;
    c->logging_on = loggingOn;
    plant_defaults(&c->d);
    if (plant_open(&c->d, resourcePath, log_fmi3, c) != CORE_OK) {
        plant_close(&c->d);
        free(c);
        return NULL;
    }
    return c;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String token,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn, fmi3InstanceEnvironment env,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName; (void)visible;
#ifdef MODEL_EXCHANGE
    return new_instance(token, resourcePath, loggingOn, env, logMessage);
#else
    (void)token; (void)resourcePath; (void)loggingOn;
    if (logMessage) logMessage(env, fmi3Error, "logStatusError", "Model Exchange is not supported");
    return NULL;
#endif
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String token,
                                         fmi3String resourcePath, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)instanceName; (void)visible; (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables; (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
#ifdef MODEL_EXCHANGE
    (void)token; (void)resourcePath; (void)loggingOn; (void)eventModeUsed;
    if (logMessage) logMessage(env, fmi3Error, "logStatusError", "Co-Simulation is not supported");
    return NULL;
#else
    if (eventModeUsed) {
        if (logMessage)
            logMessage(env, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: event mode requested (not supported)");
        return NULL;
    }
    return new_instance(token, resourcePath, loggingOn, env, logMessage);
#endif
}

void fmi3FreeInstance(fmi3Instance c) {
    if (!c) return;
    plant_close(&((Instance *)c)->d);
    free(c);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    Instance *inst = (Instance *)c;
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    inst->d.start_time = startTime;
    inst->d.mode = MODE_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) {
    Instance *inst = (Instance *)c;
    plant_start(&inst->d, inst->d.start_time);
    inst->d.mode = MODE_STEP;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance c) { ((Instance *)c)->d.mode = MODE_TERMINATED; return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) { plant_defaults(&((Instance *)c)->d); return fmi3OK; }

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                          fmi3Float64 values[], size_t nValues) {
    Instance *inst = (Instance *)c;
    size_t i;
    if (nValues != nvr) return unsupported(c, "fmi3GetFloat64 with arrays");
    for (i = 0; i < nvr; i++) {
        if (plant_get(&inst->d, vr[i], &values[i]) != CORE_OK) {
            core_log(log_fmi3, c, CORE_ERROR, "fmi3GetFloat64: unknown value reference %u", vr[i]);
            return fmi3Error;
        }
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                          const fmi3Float64 values[], size_t nValues) {
    Instance *inst = (Instance *)c;
    size_t i;
    if (nValues != nvr) return unsupported(c, "fmi3SetFloat64 with arrays");
    for (i = 0; i < nvr; i++)
        if (plant_set(&inst->d, vr[i], values[i], log_fmi3, c) != CORE_OK) return fmi3Error;
    return fmi3OK;
}

/* Variables of other types do not exist in these FMUs. */
#define NO_GET(NAME, T)                                                                  \
    fmi3Status NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, T values[], \
                    size_t nValues) {                                                    \
        (void)vr; (void)values; (void)nValues;                                           \
        return nvr ? unsupported(c, #NAME) : fmi3OK;                                     \
    }
#define NO_SET(NAME, T)                                                                  \
    fmi3Status NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,           \
                    const T values[], size_t nValues) {                                  \
        (void)vr; (void)values; (void)nValues;                                           \
        return nvr ? unsupported(c, #NAME) : fmi3OK;                                     \
    }
NO_GET(fmi3GetFloat32, fmi3Float32)
NO_GET(fmi3GetInt8, fmi3Int8)
NO_GET(fmi3GetUInt8, fmi3UInt8)
NO_GET(fmi3GetInt16, fmi3Int16)
NO_GET(fmi3GetUInt16, fmi3UInt16)
NO_GET(fmi3GetInt32, fmi3Int32)
NO_GET(fmi3GetUInt32, fmi3UInt32)
NO_GET(fmi3GetInt64, fmi3Int64)
NO_GET(fmi3GetUInt64, fmi3UInt64)
NO_GET(fmi3GetBoolean, fmi3Boolean)
NO_GET(fmi3GetString, fmi3String)
NO_SET(fmi3SetFloat32, fmi3Float32)
NO_SET(fmi3SetInt8, fmi3Int8)
NO_SET(fmi3SetUInt8, fmi3UInt8)
NO_SET(fmi3SetInt16, fmi3Int16)
NO_SET(fmi3SetUInt16, fmi3UInt16)
NO_SET(fmi3SetInt32, fmi3Int32)
NO_SET(fmi3SetUInt32, fmi3UInt32)
NO_SET(fmi3SetInt64, fmi3Int64)
NO_SET(fmi3SetUInt64, fmi3UInt64)
NO_SET(fmi3SetBoolean, fmi3Boolean)
NO_SET(fmi3SetString, fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)vr; (void)valueSizes; (void)values; (void)nValues;
    return nvr ? unsupported(c, "fmi3GetBinary") : fmi3OK;
}
fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)vr; (void)valueSizes; (void)values; (void)nValues;
    return nvr ? unsupported(c, "fmi3SetBinary") : fmi3OK;
}

fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *state) {
    Instance *inst = (Instance *)c;
    PlantData *copy = *state ? (PlantData *)*state : (PlantData *)malloc(sizeof(PlantData));
    if (!copy) return fmi3Error;
    *copy = inst->d;
    *state = copy;
    return fmi3OK;
}
fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState state) {
    if (!state) return unsupported(c, "fmi3SetFMUState with a NULL state");
    ((Instance *)c)->d = *(PlantData *)state;
    return fmi3OK;
}
fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *state) {
    (void)c;
    if (state && *state) { free(*state); *state = NULL; }
    return fmi3OK;
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) { return unsupported(c, "fmi3EnterConfigurationMode"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) { return unsupported(c, "fmi3ExitConfigurationMode"); }

#ifdef MODEL_EXCHANGE
/* Model exchange: the importer integrates der(x) = plant_rhs(x, u, tau, par); no events. */
fmi3Status fmi3EnterEventMode(fmi3Instance c) { (void)c; return fmi3OK; }
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    (void)c;
    *discreteStatesNeedUpdate = fmi3False;
    *terminateSimulation = fmi3False;
    *nominalsOfContinuousStatesChanged = fmi3False;
    *valuesOfContinuousStatesChanged = fmi3False;
    *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    return fmi3OK;
}
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { (void)c; return fmi3OK; }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)c; (void)noSetFMUStatePriorToCurrentPoint;
    *enterEventMode = fmi3False;
    *terminateSimulation = fmi3False;
    return fmi3OK;
}
fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 time) { ((Instance *)c)->d.time = time; return fmi3OK; }
static fmi3Status check_nx(fmi3Instance c, const char *what, size_t n) {
    if (n == NX) return fmi3OK;
    core_log(log_fmi3, c, CORE_ERROR, "%s: expected %d continuous states, got %u", what, NX, (unsigned)n);
    return fmi3Error;
}
fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t n) {
    if (check_nx(c, "fmi3SetContinuousStates", n) != fmi3OK) return fmi3Error;
    memcpy(((Instance *)c)->d.x, x, sizeof(double) * NX);
    return fmi3OK;
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 dx[], size_t n) {
    PlantData *d = &((Instance *)c)->d;
    if (check_nx(c, "fmi3GetContinuousStateDerivatives", n) != fmi3OK) return fmi3Error;
    plant_rhs(d->x, PLANT_RHS_INPUT(d), d->tau, d->par, dx);
    return fmi3OK;
}
fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 z[], size_t n) {
    (void)z;
    return n ? unsupported(c, "fmi3GetEventIndicators with indicators") : fmi3OK;
}
fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n) {
    if (check_nx(c, "fmi3GetContinuousStates", n) != fmi3OK) return fmi3Error;
    memcpy(x, ((Instance *)c)->d.x, sizeof(double) * NX);
    return fmi3OK;
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 nominals[], size_t n) {
    size_t i;
    if (check_nx(c, "fmi3GetNominalsOfContinuousStates", n) != fmi3OK) return fmi3Error;
    for (i = 0; i < n; i++) nominals[i] = 1.0;
    return fmi3OK;
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n) { (void)c; *n = 0; return fmi3OK; }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n) { (void)c; *n = NX; return fmi3OK; }
#endif

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Instance *inst = (Instance *)c;
    int rc;
    (void)currentCommunicationPoint; (void)noSetFMUStatePriorToCurrentPoint;
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    if (inst->d.mode != MODE_STEP) {
        core_log(log_fmi3, c, CORE_ERROR, "fmi3DoStep called before initialization finished");
        return fmi3Error;
    }
    rc = plant_step(&inst->d, communicationStepSize, log_fmi3, c);
    *lastSuccessfulTime = inst->d.time;
    return rc == CORE_OK ? fmi3OK : fmi3Error;
}

