/* plant_core.h -- the plant itself, independent of the FMI version.
 *
 * Included once by fmi2_plant.c or fmi3_plant.c.  The generated header
 * "model.h" defines the dimensions, the value references and either the
 * matrices of a discrete-time linear plant (PLANT_DISCRETE) or the right-hand
 * side of a continuous-time plant integrated by fixed-step RK4.  With
 * PLANT_FEEDTHROUGH the output also depends on the inputs at the same instant,
 * y = C x + D_U u + D_TAU tau, so it changes when an input is set.
 *
 * A plant with several channels (NU inputs, NY outputs, defined in model.h;
 * 1 and 1 by default) has BU[NX][NU] and C_ROW[NY][NX], and its right-hand side
 * takes the input array: plant_rhs(x, u, tau, p, dx) with `const double *u`
 * (a SISO plant's takes `double u`; PLANT_RHS_INPUT passes the right one).
 *
 * Value references: 0 .. NU-1 the inputs u, NU tau, NU+1 .. NU+NY the outputs y,
 * then the states x, then x0, then parameters, then time (VR_TIME), then (model
 * exchange variants, MODEL_EXCHANGE) the state derivatives der(x) (VR_DER).
 * A SISO plant: 0 u, 1 tau, 2 y, 3.. x.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "model.h"
#include "core_log.h"

#ifndef NU
#define NU 1
#endif
#ifndef NY
#define NY 1
#endif
#if NU == 1
#define PLANT_RHS_INPUT(d) ((d)->u[0])
#else
#define PLANT_RHS_INPUT(d) ((d)->u)
#endif

#define VR_U 0
#define VR_TAU NU
#define VR_Y (NU + 1)
#define VR_X (NU + 1 + NY)
#define VR_X0 (VR_X + NX)
#define VR_PAR (VR_X0 + NX)
#define VR_TIME (VR_PAR + NPAR)
#define VR_DER (VR_TIME + 1)
#define N_VR (VR_DER + NX)


typedef struct {
    double x[NX];
    double x0[NX];
    double par[NPAR > 0 ? NPAR : 1];
    double u[NU], tau;
    double start_time;
    double time;
    long long n_steps;
    int mode;
} PlantData;

static void plant_defaults(PlantData *d) {
    int i;
    memset(d, 0, sizeof *d);
    for (i = 0; i < NX; i++) d->x0[i] = X0_START[i];
#if NPAR > 0
    for (i = 0; i < NPAR; i++) d->par[i] = PAR_START[i];
#endif
    d->mode = MODE_INSTANTIATED;
}

/* Resources: a plant needs none (the feedforward core, feedforward_core.h, loads its table here). */
static int plant_open(PlantData *d, const char *resources, core_logger log, void *instance) {
    (void)d; (void)resources; (void)log; (void)instance;
    return CORE_OK;
}

static void plant_close(PlantData *d) { (void)d; }

static void plant_start(PlantData *d, double start_time) {
    memcpy(d->x, d->x0, sizeof d->x);
    d->start_time = start_time;
    d->time = start_time;
    d->n_steps = 0;
}

static double plant_output(const PlantData *d, int k) {
    double y = 0.0;
    int i;
    for (i = 0; i < NX; i++) y += C_ROW[k][i] * d->x[i];
#ifdef PLANT_FEEDTHROUGH
    y += D_U * d->u[0] + D_TAU * d->tau;
#endif
    return y;
}

#ifdef PLANT_DISCRETE
static int plant_step(PlantData *d, double h, core_logger log, void *instance) {
    double next[NX];
    int i, j;
    if (fabs(h - SAMPLE_TIME) > 1e-9 * SAMPLE_TIME) {
        core_log(log, instance, CORE_ERROR,
                 "doStep: communication step size %.17g is not the sample time %.17g "
                 "of this discrete-time plant; call doStep with step size %.17g",
                 h, SAMPLE_TIME, SAMPLE_TIME);
        return CORE_ERROR;
    }
    for (i = 0; i < NX; i++) {
        double s = BU[i][0] * d->u[0];
        for (j = 1; j < NU; j++) s += BU[i][j] * d->u[j];
        s += BTAU[i] * d->tau;
        for (j = 0; j < NX; j++) s += A[i][j] * d->x[j];
        next[i] = s;
    }
    memcpy(d->x, next, sizeof next);
    d->n_steps++;
    d->time = d->start_time + (double)d->n_steps * SAMPLE_TIME;
    return CORE_OK;
}
#else
static int plant_step(PlantData *d, double h, core_logger log, void *instance) {
    double k1[NX], k2[NX], k3[NX], k4[NX], tmp[NX];
    const double dt = h / N_SUBSTEPS;
    int s, i;
    if (!(h > 0.0)) {
        core_log(log, instance, CORE_ERROR, "doStep: step size %.17g must be positive", h);
        return CORE_ERROR;
    }
    for (s = 0; s < N_SUBSTEPS; s++) {
        plant_rhs(d->x, PLANT_RHS_INPUT(d), d->tau, d->par, k1);
        for (i = 0; i < NX; i++) tmp[i] = d->x[i] + 0.5 * dt * k1[i];
        plant_rhs(tmp, PLANT_RHS_INPUT(d), d->tau, d->par, k2);
        for (i = 0; i < NX; i++) tmp[i] = d->x[i] + 0.5 * dt * k2[i];
        plant_rhs(tmp, PLANT_RHS_INPUT(d), d->tau, d->par, k3);
        for (i = 0; i < NX; i++) tmp[i] = d->x[i] + dt * k3[i];
        plant_rhs(tmp, PLANT_RHS_INPUT(d), d->tau, d->par, k4);
        for (i = 0; i < NX; i++)
            d->x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    d->n_steps++;
    d->time += h;
    return CORE_OK;
}
#endif

static int plant_get(const PlantData *d, unsigned int vr, double *value) {
    if (vr < VR_TAU) *value = d->u[vr - VR_U];
    else if (vr == VR_TAU) *value = d->tau;
    else if (vr < VR_X) *value = plant_output(d, (int)(vr - VR_Y));
    else if (vr < VR_X0) *value = d->x[vr - VR_X];
    else if (vr < VR_PAR) *value = d->x0[vr - VR_X0];
    else if (vr < VR_TIME) *value = d->par[vr - VR_PAR];
    else if (vr == VR_TIME) *value = d->time;
#if defined(MODEL_EXCHANGE) && !defined(PLANT_DISCRETE)
    else if (vr >= VR_DER && vr < VR_DER + NX) {
        double dx[NX];
        plant_rhs(d->x, PLANT_RHS_INPUT(d), d->tau, d->par, dx);
        *value = dx[vr - VR_DER];
    }
#endif
    else return CORE_ERROR;
    return CORE_OK;
}

static int plant_set(PlantData *d, unsigned int vr, double value, core_logger log, void *instance) {
    const int configurable = d->mode == MODE_INSTANTIATED || d->mode == MODE_INITIALIZATION;
    if (vr < VR_TAU) d->u[vr - VR_U] = value;
    else if (vr == VR_TAU) d->tau = value;
    else if (vr >= VR_X0 && vr < VR_TIME) {
        if (!configurable) {
            core_log(log, instance, CORE_ERROR,
                     "value reference %u is a fixed parameter: set it before initialization", vr);
            return CORE_ERROR;
        }
        if (vr < VR_PAR) d->x0[vr - VR_X0] = value;
        else d->par[vr - VR_PAR] = value;
    } else {
        core_log(log, instance, CORE_ERROR, "value reference %u cannot be set", vr);
        return CORE_ERROR;
    }
    return CORE_OK;
}
