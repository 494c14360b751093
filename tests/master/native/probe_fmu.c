/* Probe: a small FMI 2.0 co-simulation FMU in C for the master's host tests (tests/master/test_fmi_host.py
 * compiles it with cc and writes its modelDescription.xml; the variables below are listed there).
 *
 * Real     x (vr 0, output) = time;  u (1, input);  y (2, output) = u + 1 after each step;
 *          t_end (3, parameter): the model ends at t_end: the step reaching it returns fmi2Discard with
 *          fmi2Terminated true and fmi2LastSuccessfulTime = t_end;  g (4, parameter, m/s2, 0..100);
 *          discard_at (5, parameter): a step that would pass it returns fmi2Discard (not terminated);
 *          T_cold (6, parameter, degC: K with offset 273.15 in the UnitDefinitions);
 *          fatal_at (7, parameter): a step that would pass it logs why and returns fmi2Fatal
 * Integer  n (0, output) = steps taken;  k (1, input);  k_out (2, output) = k;
 *          fail_init (3, parameter, 0..2): 1 fails fmi2ExitInitializationMode with a logged error,
 *          2 logs a warning there and goes on
 * Enum     mode (10, output) = 1 + n mod 3;  mode_in (11, input, 1..3);  mode_out (12, output) = mode_in
 * Boolean  b (0, output) = n odd;  b_in (1, input);  b_out (2, output) = b_in;  b_not (3, output) = !b_in
 * String   label (0, output) = "step <n>";  s_in (1, input);  s_out (2, output) = s_in
 *
 * fmi2Instantiate with a GUID other than PROBE_GUID logs an error and returns NULL. Every call checks the FMI
 * 2.0 state machine and logs "<function>: Illegal call sequence" with fmi2Error when it is out of order. With
 * $PROBE_TRACE set, each instantiate, terminate and free is appended to that file ("<call> <instance>"), and so is
 * any other call after fmi2Fatal ("after-fatal <function> <instance>"), which FMI 2.0 §2.1.3 forbids.
 * Messages are logged with the categories logStatusError / logStatusWarning (always) and logEvents (each
 * step, only when enabled by loggingOn or fmi2SetDebugLogging).
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifndef PROBE_GUID
#define PROBE_GUID "{rebcosim-probe-1}"
#endif
#define STR 64

typedef enum { INSTANTIATED, INITIALIZING, STEPPING, TERMINATED, FATAL } Phase;

typedef struct {
    double time, u, y, t_end, g, discard_at, T_cold, fatal_at;
    int n, k, k_out, fail_init, mode_in, mode_out, b_in, b_out, b_not, terminated;
    char s_in[STR], s_out[STR], label[STR];
} Data;

typedef struct {
    Data data;
    Phase phase;
    int log_events;
    char name[STR];
    fmi2CallbackFunctions cb;
} Instance;

static void trace(const char *call, const char *name) {
    const char *path = getenv("PROBE_TRACE");
    if (!path || !*path) return;
    FILE *f = fopen(path, "a");
    if (!f) return;
    fprintf(f, "%s %s\n", call, name);
    fclose(f);
}

static void say(Instance *inst, fmi2Status status, const char *category, const char *fmt, ...) {
    char text[256];
    va_list args;
    va_start(args, fmt);
    vsnprintf(text, sizeof text, fmt, args);
    va_end(args);
    if (inst->cb.logger) inst->cb.logger(inst->cb.componentEnvironment, inst->name, status, category, "%s", text);
}

static fmi2Status illegal(Instance *inst, const char *function) {
    say(inst, fmi2Error, "logStatusError", "%s: Illegal call sequence", function);
    return fmi2Error;
}

#define REQUIRE(cond, function) \
    if (!(cond)) return illegal(inst, function)

/* a call after fmi2Fatal: traced, so the tests see the master make it */
#define NOT_AFTER_FATAL(function)                         \
    if (inst->phase == FATAL) {                           \
        trace("after-fatal " function, inst->name);       \
        return fmi2Fatal;                                 \
    }

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[]) {
    Instance *inst = (Instance *)c;
    int events = n == 0;
    for (size_t i = 0; i < n; i++) {
        if (strcmp(cats[i], "logEvents") == 0) events = 1;
        else if (strcmp(cats[i], "logStatusError") && strcmp(cats[i], "logStatusWarning")) {
            say(inst, fmi2Error, "logStatusError", "fmi2SetDebugLogging: unknown category %s", cats[i]);
            return fmi2Error;
        }
    }
    inst->log_events = on && events;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean loggingOn) {
    if (!functions || !functions->logger) return NULL;
    if (!guid || strcmp(guid, PROBE_GUID) != 0) {
        functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                          "fmi2Instantiate: wrong GUID %s, expected %s", guid ? guid : "(null)", PROBE_GUID);
        return NULL;
    }
    if (type != fmi2CoSimulation) return NULL;
    Instance *inst = (Instance *)calloc(1, sizeof(Instance));
    if (!inst) return NULL;
    inst->cb = *functions;
    inst->log_events = loggingOn;
    snprintf(inst->name, STR, "%s", name);
    Data *d = &inst->data;
    d->t_end = d->discard_at = d->fatal_at = 1e300;
    d->b_not = 1;
    d->g = 9.81;
    d->mode_in = d->mode_out = 1;
    strcpy(d->s_in, "a");
    strcpy(d->s_out, "a");
    strcpy(d->label, "step 0");
    inst->phase = INSTANTIATED;
    trace("instantiate", name);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (!inst) {
        trace("free", "(null)");
        return;
    }
    trace(inst->phase == FATAL ? "after-fatal fmi2FreeInstance" : "free", inst->name);
    free(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real start, fmi2Boolean stopDef,
                               fmi2Real stop) {
    Instance *inst = (Instance *)c;
    REQUIRE(inst->phase == INSTANTIATED, "fmi2SetupExperiment");
    inst->data.time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Instance *inst = (Instance *)c;
    REQUIRE(inst->phase == INSTANTIATED, "fmi2EnterInitializationMode");
    inst->phase = INITIALIZING;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *inst = (Instance *)c;
    REQUIRE(inst->phase == INITIALIZING, "fmi2ExitInitializationMode");
    if (inst->data.fail_init == 1) {
        say(inst, fmi2Error, "logStatusError", "fail_init = 1: the probe refuses to initialise");
        return fmi2Error;
    }
    if (inst->data.fail_init == 2) say(inst, fmi2Warning, "logStatusWarning", "fail_init = 2: initialised anyway");
    inst->phase = STEPPING;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    Instance *inst = (Instance *)c;
    NOT_AFTER_FATAL("fmi2Terminate");
    trace("terminate", inst->name);
    REQUIRE(inst->phase == STEPPING, "fmi2Terminate");
    inst->phase = TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) { return fmi2Error; }

static double *real_ref(Data *d, fmi2ValueReference vr) {
    double *refs[] = {&d->time, &d->u, &d->y, &d->t_end, &d->g, &d->discard_at, &d->T_cold, &d->fatal_at};
    return vr < 8 ? refs[vr] : NULL;
}

static int *int_ref(Data *d, fmi2ValueReference vr) {
    switch (vr) {
        case 0: return &d->n;
        case 1: return &d->k;
        case 2: return &d->k_out;
        case 3: return &d->fail_init;
        case 11: return &d->mode_in;
        case 12: return &d->mode_out;
        default: return NULL;
    }
}

static char *str_ref(Data *d, fmi2ValueReference vr) {
    char *refs[] = {d->label, d->s_in, d->s_out};
    return vr < 3 ? refs[vr] : NULL;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Instance *inst = (Instance *)c;
    NOT_AFTER_FATAL("fmi2GetReal");
    for (size_t i = 0; i < nvr; i++) {
        double *p = real_ref(&inst->data, vr[i]);
        if (!p) return illegal(inst, "fmi2GetReal");
        value[i] = *p;
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Instance *inst = (Instance *)c;
    NOT_AFTER_FATAL("fmi2SetReal");
    for (size_t i = 0; i < nvr; i++) {
        double *p = real_ref(&inst->data, vr[i]);
        if (!p || vr[i] == 0 || vr[i] == 2) return illegal(inst, "fmi2SetReal");
        if (vr[i] >= 3) REQUIRE(inst->phase == INSTANTIATED, "fmi2SetReal(parameter)");
        *p = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    Instance *inst = (Instance *)c;
    NOT_AFTER_FATAL("fmi2GetInteger");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == 10) {
            value[i] = 1 + inst->data.n % 3;
            continue;
        }
        int *p = int_ref(&inst->data, vr[i]);
        if (!p) return illegal(inst, "fmi2GetInteger");
        value[i] = *p;
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    Instance *inst = (Instance *)c;
    NOT_AFTER_FATAL("fmi2SetInteger");
    for (size_t i = 0; i < nvr; i++) {
        int *p = int_ref(&inst->data, vr[i]);
        if (!p || vr[i] == 0 || vr[i] == 2 || vr[i] == 12) return illegal(inst, "fmi2SetInteger");
        if (vr[i] == 11 && (value[i] < 1 || value[i] > 3)) {
            say(inst, fmi2Error, "logStatusError", "mode_in = %d: not a value of the enumeration Mode (1..3)",
                value[i]);
            return fmi2Error;
        }
        *p = value[i];
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    Instance *inst = (Instance *)c;
    NOT_AFTER_FATAL("fmi2GetBoolean");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == 0) value[i] = inst->data.n % 2;
        else if (vr[i] == 1) value[i] = inst->data.b_in;
        else if (vr[i] == 2) value[i] = inst->data.b_out;
        else if (vr[i] == 3) value[i] = inst->data.b_not;
        else return illegal(inst, "fmi2GetBoolean");
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    Instance *inst = (Instance *)c;
    NOT_AFTER_FATAL("fmi2SetBoolean");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] != 1) return illegal(inst, "fmi2SetBoolean");
        inst->data.b_in = value[i] != 0;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    Instance *inst = (Instance *)c;
    NOT_AFTER_FATAL("fmi2GetString");
    for (size_t i = 0; i < nvr; i++) {
        char *p = str_ref(&inst->data, vr[i]);
        if (!p) return illegal(inst, "fmi2GetString");
        value[i] = p;
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    Instance *inst = (Instance *)c;
    NOT_AFTER_FATAL("fmi2SetString");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] != 1) return illegal(inst, "fmi2SetString");
        snprintf(inst->data.s_in, STR, "%s", value[i] ? value[i] : "");
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    Instance *inst = (Instance *)c;
    Data *d = &inst->data;
    NOT_AFTER_FATAL("fmi2DoStep");
    REQUIRE(inst->phase == STEPPING && !d->terminated, "fmi2DoStep");
    double end = t + h;
    if (end > d->fatal_at * (1 + 1e-12)) {
        say(inst, fmi2Fatal, "logStatusError", "fatal_at = %g s reached: the probe's computations are corrupted",
            d->fatal_at);
        inst->phase = FATAL;
        return fmi2Fatal;
    }
    if (end > d->discard_at * (1 + 1e-12)) {
        say(inst, fmi2Discard, "logStatusError", "cannot step past discard_at = %g s (asked for t = %g s)",
            d->discard_at, end);
        return fmi2Discard;
    }
    int ends = end >= d->t_end * (1 - 1e-12);
    if (ends) end = d->t_end;
    d->time = end;
    d->y = d->u + 1.0;
    d->n += 1;
    d->k_out = d->k;
    d->mode_out = d->mode_in;
    d->b_out = d->b_in;
    d->b_not = !d->b_in;
    snprintf(d->s_out, STR, "%s", d->s_in);
    snprintf(d->label, STR, "step %d", d->n);
    if (inst->log_events) say(inst, fmi2OK, "logEvents", "step %d to t = %g s", d->n, end);
    if (ends && t + h > d->t_end * (1 + 1e-12)) {
        d->terminated = 1;
        say(inst, fmi2Discard, "logEvents", "the model ends at t_end = %g s", d->t_end);
        return fmi2Discard;
    }
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) { return fmi2Discard; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (s != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = ((Instance *)c)->data.time;
    return fmi2OK;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) { return fmi2Discard; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    if (s != fmi2Terminated) return fmi2Discard;
    *value = ((Instance *)c)->data.terminated;
    return fmi2OK;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) { return fmi2Discard; }

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    Instance *inst = (Instance *)c;
    NOT_AFTER_FATAL("fmi2GetFMUstate");
    if (*state == NULL) *state = malloc(sizeof(Data));
    if (*state == NULL) return fmi2Error;
    memcpy(*state, &((Instance *)c)->data, sizeof(Data));
    return fmi2OK;
}
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    Instance *inst = (Instance *)c;
    NOT_AFTER_FATAL("fmi2SetFMUstate");
    memcpy(&((Instance *)c)->data, state, sizeof(Data));
    return fmi2OK;
}
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    Instance *inst = (Instance *)c;
    NOT_AFTER_FATAL("fmi2FreeFMUstate");
    free(*state);
    *state = NULL;
    return fmi2OK;
}
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    *size = sizeof(Data);
    return fmi2OK;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    if (size < sizeof(Data)) return fmi2Error;
    memcpy(bytes, state, sizeof(Data));
    return fmi2OK;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    if (size != sizeof(Data)) return fmi2Error;
    *state = malloc(sizeof(Data));
    if (*state == NULL) return fmi2Error;
    memcpy(*state, bytes, sizeof(Data));
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real dz[], fmi2Real du[]) {
    return fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real value[]) {
    return fmi2Error;
}
