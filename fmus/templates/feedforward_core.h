/* feedforward_core.h -- a table played at zero-order hold: the core of the feedforward FMU.
 *
 * Installed as sources/plant_core.h of a feedforward source FMU, so that the plant wrappers
 * fmi2_plant.c and fmi3_plant.c serve it unchanged: it offers the same PlantData / plant_*
 * interface as plant_core.h.  The generated "model.h" defines MODEL_TOKEN, SAMPLE_TIME,
 * N_ROWS, N_COLS (time plus one column per output), TABLE_NAME and TABLE_FILE.
 *
 * The table is read from the FMU's resources (TABLE_FILE) when the instance is made
 * (plant_open): a Modelica CombiTimeTable text file, "#1", then "double TABLE_NAME(N_ROWS,
 * N_COLS)", then N_ROWS rows "time value ...", comments starting with '#' -- the file
 * `smcilc export --format modelica` writes.  Output j (value reference j) at time t is column
 * j + 1 of the last row whose time is <= t + TIME_TOL: a zero-order hold (Modelica's
 * ConstantSegments), the first row before the table starts, the last row after it ends
 * (HoldLastPoint).  Time advances as anchor + n * h while the communication step h stays the
 * same (the master's t0 + k h, bit for bit); any positive step is accepted.
 *
 * Value references: 0 .. NY - 1 the outputs, NY time.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "model.h"

#define NY (N_COLS - 1)
#define VR_TIME NY
#define TIME_TOL (1e-9 * SAMPLE_TIME)
#define MAX_PATH_CHARS 4096
#define MAX_TABLE_BYTES ((long)N_ROWS * N_COLS * 40L + 65536L)
#define CORE_LOG_CHARS (MAX_PATH_CHARS + 256)
#include "core_log.h"


typedef struct {
    double *table; /* N_ROWS x N_COLS, row-major, read once per instance; plant_close frees it */
    double start_time;
    double time;
    double anchor; /* time when the current step size started */
    double step;   /* current communication step size (0 before the first step) */
    long long n_steps;
    int mode;
} PlantData;

static void plant_defaults(PlantData *d) {
    double *table = d->table; /* the table outlives a reset */
    memset(d, 0, sizeof *d);
    d->table = table;
    d->mode = MODE_INSTANTIATED;
}

static int hex_digit(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* The table file's path from the resource location: an FMI 2 file URI (file:///dir, file:/dir,
 * file://localhost/dir; percent-encoded) or an FMI 3 path (ending with a separator). */
static int table_path(const char *resources, char *path, size_t size) {
    const char *p = resources;
    size_t n = 0;
    int uri = 0;
    if (!p) return CORE_ERROR;
    if (strncmp(p, "file://localhost/", 17) == 0) { p += 16; uri = 1; }
    else if (strncmp(p, "file:///", 8) == 0) { p += 7; uri = 1; }
    else if (strncmp(p, "file:/", 6) == 0) { p += 5; uri = 1; }
    if (uri && p[0] == '/' && p[1] && p[2] == ':') p++; /* file:///C:/... */
    for (; *p; p++) {
        char c = *p;
        if (uri && c == '%') {
            int hi = hex_digit(p[1]), lo = hi < 0 ? -1 : hex_digit(p[2]);
            if (lo < 0) return CORE_ERROR;
            c = (char)(hi * 16 + lo);
            p += 2;
        }
        if (n + 1 >= size) return CORE_ERROR;
        path[n++] = c;
    }
    if (n == 0 || (path[n - 1] != '/' && path[n - 1] != '\\')) {
        if (n + 1 >= size) return CORE_ERROR;
        path[n++] = '/';
    }
    if (n + strlen(TABLE_FILE) + 1 > size) return CORE_ERROR;
    strcpy(path + n, TABLE_FILE);
    return CORE_OK;
}

/* Skip blanks, commas and '#' comments (to the end of the line). */
static const char *skip_separators(const char *p) {
    for (;;) {
        while (*p == ' ' || *p == '\t' || *p == '\r' || *p == '\n' || *p == ',' || *p == ';') p++;
        if (*p != '#') return p;
        while (*p && *p != '\n') p++;
    }
}

static const char *next_line(const char *p) {
    while (*p && *p != '\n') p++;
    return *p ? p + 1 : p;
}

/* Parse the CombiTimeTable text into table; on failure write the reason into why. */
static int parse_table(const char *text, double *table, char *why, size_t why_size) {
    const char *p = text;
    char name[64];
    int rows = 0, cols = 0, i, consumed = 0;
    while (*p == ' ' || *p == '\t') p++;
    if (strncmp(p, "#1", 2) != 0) {
        snprintf(why, why_size, "the first line is not \"#1\" (the text format of Modelica tables)");
        return CORE_ERROR;
    }
    p = next_line(p);
    for (;;) { /* comment and blank lines up to the table header */
        while (*p == ' ' || *p == '\t' || *p == '\r' || *p == '\n') p++;
        if (*p != '#') break;
        p = next_line(p);
    }
    if (sscanf(p, "double %63[^( \t\r\n] ( %d , %d )%n", name, &rows, &cols, &consumed) != 3 || !consumed) {
        snprintf(why, why_size, "no table header \"double %s(%d, %d)\"", TABLE_NAME, N_ROWS, N_COLS);
        return CORE_ERROR;
    }
    if (strcmp(name, TABLE_NAME) != 0 || rows != N_ROWS || cols != N_COLS) {
        snprintf(why, why_size, "table %s(%d, %d) found, this FMU plays %s(%d, %d)", name, rows, cols,
                 TABLE_NAME, N_ROWS, N_COLS);
        return CORE_ERROR;
    }
    p = next_line(p + consumed);
    for (i = 0; i < N_ROWS * N_COLS; i++) {
        char *end;
        p = skip_separators(p);
        table[i] = strtod(p, &end);
        if (end == p || !isfinite(table[i])) {
            snprintf(why, why_size, "row %d, column %d: %s", i / N_COLS + 1, i % N_COLS + 1,
                     end == p ? (*p ? "not a number" : "the file ends early") : "not finite");
            return CORE_ERROR;
        }
        p = end;
    }
    if (*skip_separators(p)) {
        snprintf(why, why_size, "more than %d x %d values", N_ROWS, N_COLS);
        return CORE_ERROR;
    }
    for (i = 1; i < N_ROWS; i++) {
        if (!(table[i * N_COLS] > table[(i - 1) * N_COLS])) {
            snprintf(why, why_size, "row %d: time %.17g does not increase", i + 1, table[i * N_COLS]);
            return CORE_ERROR;
        }
    }
    return CORE_OK;
}

/* Read the table from the resources (called once per instance, right after instantiation). */
static int plant_open(PlantData *d, const char *resources, core_logger log, void *instance) {
    char path[MAX_PATH_CHARS], why[512];
    char *text;
    long size;
    size_t got;
    FILE *fh;
    int rc;
    if (table_path(resources, path, sizeof path) != CORE_OK) {
        core_log(log, instance, CORE_ERROR, "feedforward table: cannot use the resource location %s",
                 resources ? resources : "(null)");
        return CORE_ERROR;
    }
    fh = fopen(path, "rb");
    if (!fh) {
        core_log(log, instance, CORE_ERROR, "feedforward table: cannot open %s", path);
        return CORE_ERROR;
    }
    if (fseek(fh, 0, SEEK_END) != 0 || (size = ftell(fh)) < 0 || size > MAX_TABLE_BYTES ||
        fseek(fh, 0, SEEK_SET) != 0) {
        fclose(fh);
        core_log(log, instance, CORE_ERROR, "feedforward table: %s is unreadable or larger than %ld bytes",
                 path, MAX_TABLE_BYTES);
        return CORE_ERROR;
    }
    text = (char *)malloc((size_t)size + 1);
    d->table = (double *)malloc(sizeof(double) * N_ROWS * N_COLS);
    if (!text || !d->table) {
        free(text);
        fclose(fh);
        core_log(log, instance, CORE_ERROR, "feedforward table: out of memory");
        return CORE_ERROR;
    }
    got = fread(text, 1, (size_t)size, fh);
    fclose(fh);
    text[got] = '\0';
    rc = got == (size_t)size ? parse_table(text, d->table, why, sizeof why) : CORE_ERROR;
    if (got != (size_t)size) snprintf(why, sizeof why, "read %lu of %ld bytes", (unsigned long)got, size);
    free(text);
    if (rc != CORE_OK) core_log(log, instance, CORE_ERROR, "feedforward table %s: %s", path, why);
    return rc;
}

static void plant_close(PlantData *d) {
    free(d->table);
    d->table = NULL;
}

static void plant_start(PlantData *d, double start_time) {
    d->start_time = start_time;
    d->time = start_time;
    d->anchor = start_time;
    d->step = 0.0;
    d->n_steps = 0;
}

static int plant_step(PlantData *d, double h, core_logger log, void *instance) {
    if (!(h > 0.0)) {
        core_log(log, instance, CORE_ERROR, "doStep: step size %.17g must be positive", h);
        return CORE_ERROR;
    }
    if (h != d->step) {
        d->anchor = d->time;
        d->step = h;
        d->n_steps = 0;
    }
    d->n_steps++;
    d->time = d->anchor + (double)d->n_steps * h;
    return CORE_OK;
}

/* Index of the row played at time t: the last row starting at or before t (within TIME_TOL). */
static int row_at(const double *table, double t) {
    int lo = 0, hi = N_ROWS - 1;
    while (lo < hi) {
        int mid = lo + (hi - lo + 1) / 2;
        if (table[mid * N_COLS] <= t + TIME_TOL) lo = mid;
        else hi = mid - 1;
    }
    return lo;
}

static int plant_get(const PlantData *d, unsigned int vr, double *value) {
    if (vr < NY) *value = d->table[row_at(d->table, d->time) * N_COLS + 1 + vr];
    else if (vr == VR_TIME) *value = d->time;
    else return CORE_ERROR;
    return CORE_OK;
}

static int plant_set(PlantData *d, unsigned int vr, double value, core_logger log, void *instance) {
    (void)d; (void)value;
    core_log(log, instance, CORE_ERROR, "value reference %u cannot be set: the feedforward FMU has outputs only", vr);
    return CORE_ERROR;
}
