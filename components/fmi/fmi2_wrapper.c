/* The project's FMI 2.0 co-simulation layer, shared by every component.
 *
 * Everything FMI lives here: the instance state machine (one mask of allowed
 * states per function, checked in one place), argument checks, range checks
 * from the generated variable table, the logger, lazy output evaluation and
 * FMU-state copies. The physics lives in each component's model.c. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmi_model.h"

typedef enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT_MODE = 1 << 1,
    ST_STEP_COMPLETE = 1 << 2,
    ST_TERMINATED = 1 << 3,
    ST_ERROR = 1 << 4
} State;

#define ST_ANY (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE | ST_TERMINATED | ST_ERROR)
#define ST_READABLE (ST_INIT_MODE | ST_STEP_COMPLETE | ST_TERMINATED | ST_ERROR)
#define ST_SETTABLE (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE)

struct ModelInstance {
    char *name;
    fmi2CallbackFunctions callbacks;
    int logging_on;
    State state;
    double time;
    int outputs_stale;  /* an input, parameter or the state changed since outputs were computed */
    ModelData m;
};

/* An FMU state: the whole instance but its name and callbacks. */
#define SNAPSHOT_MAGIC 0x53434152u /* "SCAR" */
typedef struct {
    unsigned int magic;
    size_t size;
    State state;
    double time;
    int outputs_stale;
    ModelData m;
} Snapshot;

/* ---- logging ------------------------------------------------------------ */

static void emit(ModelInstance *self, fmi2Status status, const char *category,
                 const char *format, va_list args)
{
    char text[1024], message[2048];
    size_t i, n = 0;
    if (!self || !self->callbacks.logger) return;
    vsnprintf(text, sizeof text, format, args);
    /* the logger's message is itself a printf format: escape '%' so importers that format it print it as is */
    for (i = 0; text[i] && n + 2 < sizeof message; i++) {
        if (text[i] == '%') message[n++] = '%';
        message[n++] = text[i];
    }
    message[n] = '\0';
    self->callbacks.logger(self->callbacks.componentEnvironment, self->name, status, category, message);
}

void model_error(ModelInstance *self, const char *format, ...)
{
    va_list args;
    va_start(args, format);
    emit(self, fmi2Error, "logStatusError", format, args);
    va_end(args);
}

void model_warning(ModelInstance *self, const char *format, ...)
{
    va_list args;
    va_start(args, format);
    emit(self, fmi2Warning, "logStatusWarning", format, args);
    va_end(args);
}

static const char *state_name(State s)
{
    switch (s) {
    case ST_INSTANTIATED: return "instantiated";
    case ST_INIT_MODE: return "initialization mode";
    case ST_STEP_COMPLETE: return "step complete";
    case ST_TERMINATED: return "terminated";
    default: return "error";
    }
}

static int allowed(ModelInstance *self, const char *function, int mask)
{
    if (!self) return 0;
    if (self->state & mask) return 1;
    model_error(self, "%s is not allowed in state '%s'", function, state_name(self->state));
    return 0;
}

/* ---- variable table ------------------------------------------------------- */

static const VariableInfo *lookup(ModelInstance *self, fmi2ValueReference vr, VariableType type,
                                  const char *function)
{
    static const char *type_names[] = {"Real", "Integer", "Boolean"};
    const VariableInfo *v;
    if (vr < 1 || vr > MODEL_N_VARIABLES) {
        model_error(self, "%s: unknown value reference %u", function, (unsigned)vr);
        return NULL;
    }
    v = &MODEL_VARIABLE_TABLE[vr - 1];
    if (v->type != type) {
        model_error(self, "%s: variable %s (value reference %u) is of type %s", function, v->name,
                    (unsigned)vr, type_names[v->type]);
        return NULL;
    }
    return v;
}

static void *address(ModelInstance *self, const VariableInfo *v)
{
    return (char *)&self->m + v->offset;
}

/* May `v` be set now to `value`? Reports the reason when not. */
static int settable(ModelInstance *self, const VariableInfo *v, double value)
{
    if (v->causality == CAUSALITY_OUTPUT || v->causality == CAUSALITY_LOCAL) {
        model_error(self, "%s is calculated by the FMU and cannot be set", v->name);
        return 0;
    }
    if (v->causality == CAUSALITY_PARAMETER && !(self->state & (ST_INSTANTIATED | ST_INIT_MODE))) {
        model_error(self, "parameter %s is fixed after initialization", v->name);
        return 0;
    }
    if (!isfinite(value)) {
        model_error(self, "%s = %g is not a finite number", v->name, value);
        return 0;
    }
    if ((v->low_kind == BOUND_INCLUSIVE && value < v->low) ||
        (v->low_kind == BOUND_EXCLUSIVE && value <= v->low)) {
        model_error(self, "%s = %.17g is out of range: it must be %s %.17g", v->name, value,
                    v->low_kind == BOUND_INCLUSIVE ? ">=" : ">", v->low);
        return 0;
    }
    if (v->high_kind != BOUND_NONE && value > v->high) {
        model_error(self, "%s = %.17g is out of range: it must be <= %.17g", v->name, value, v->high);
        return 0;
    }
    return 1;
}

/* Bring outputs and locals up to date; on failure the instance enters the error state. */
static int refresh(ModelInstance *self)
{
    size_t i;
    int failed = 0;
    if (!self->outputs_stale || !(self->state & (ST_INIT_MODE | ST_STEP_COMPLETE))) return 1;
    if (self->state == ST_INIT_MODE) failed = model_initialize(self, &self->m, self->time);
    if (!failed) failed = model_outputs(self, &self->m, self->time);
    for (i = 0; !failed && i < MODEL_N_VARIABLES; i++) {
        const VariableInfo *v = &MODEL_VARIABLE_TABLE[i];
        if (v->type == VAR_REAL && (v->causality == CAUSALITY_OUTPUT || v->causality == CAUSALITY_LOCAL)) {
            double value = *(double *)address(self, v);
            if (!isfinite(value)) {
                model_error(self, "%s = %g is not finite at t = %.9g s", v->name, value, self->time);
                failed = 1;
            }
        }
    }
    if (failed) {
        self->state = ST_ERROR;
        return 0;
    }
    self->outputs_stale = 0;
    return 1;
}

/* ---- instance life cycle ---------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    ModelInstance *self;
    size_t n;
    (void)fmuResourceLocation;
    (void)visible;
    if (!instanceName || !functions) return NULL;
    self = calloc(1, sizeof *self);
    if (!self) return NULL;
    n = strlen(instanceName);
    self->name = malloc(n + 1);
    if (!self->name) {
        free(self);
        return NULL;
    }
    memcpy(self->name, instanceName, n + 1);
    self->callbacks = *functions;
    self->logging_on = loggingOn;
    if (fmuType != fmi2CoSimulation) {
        model_error(self, "%s supports co-simulation only", instanceName);
    } else if (!fmuGUID || strcmp(fmuGUID, INSTANTIATION_TOKEN) != 0) {
        model_error(self, "GUID %s does not match this binary's %s", fmuGUID ? fmuGUID : "(null)",
                    INSTANTIATION_TOKEN);
    } else {
        model_set_start_values(&self->m);
        self->state = ST_INSTANTIATED;
        self->outputs_stale = 1;
        return self;
    }
    free(self->name);
    free(self);
    return NULL;
}

void fmi2FreeInstance(fmi2Component c)
{
    ModelInstance *self = c;
    if (!self) return;
    free(self->name);
    free(self);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    ModelInstance *self = c;
    (void)nCategories;
    (void)categories;
    if (!allowed(self, "fmi2SetDebugLogging", ST_ANY)) return fmi2Error;
    self->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    ModelInstance *self = c;
    (void)toleranceDefined;
    (void)tolerance;
    if (!allowed(self, "fmi2SetupExperiment", ST_INSTANTIATED)) return fmi2Error;
    if (!isfinite(startTime) || (stopTimeDefined && !(stopTime >= startTime))) {
        model_error(self, "fmi2SetupExperiment: start time %g / stop time %g are not valid", startTime, stopTime);
        return fmi2Error;
    }
    self->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    ModelInstance *self = c;
    if (!allowed(self, "fmi2EnterInitializationMode", ST_INSTANTIATED)) return fmi2Error;
    self->state = ST_INIT_MODE;
    self->outputs_stale = 1;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    ModelInstance *self = c;
    if (!allowed(self, "fmi2ExitInitializationMode", ST_INIT_MODE)) return fmi2Error;
    if (model_initialize(self, &self->m, self->time)) {
        self->state = ST_ERROR;
        return fmi2Error;
    }
    self->state = ST_STEP_COMPLETE;
    self->outputs_stale = 1;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    ModelInstance *self = c;
    if (!allowed(self, "fmi2Terminate", ST_STEP_COMPLETE | ST_ERROR)) return fmi2Error;
    /* importers read final values after terminating: bring them up to date first */
    if (self->state == ST_STEP_COMPLETE && !refresh(self)) return fmi2Error;
    self->state = ST_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    ModelInstance *self = c;
    if (!allowed(self, "fmi2Reset", ST_ANY)) return fmi2Error;
    memset(&self->m, 0, sizeof self->m);
    model_set_start_values(&self->m);
    self->time = 0.0;
    self->state = ST_INSTANTIATED;
    self->outputs_stale = 1;
    return fmi2OK;
}

/* ---- get and set ------------------------------------------------------------ */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    ModelInstance *self = c;
    size_t i;
    if (!allowed(self, "fmi2GetReal", ST_READABLE)) return fmi2Error;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    if (!refresh(self)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const VariableInfo *v = lookup(self, vr[i], VAR_REAL, "fmi2GetReal");
        if (!v) return fmi2Error;
        value[i] = *(double *)address(self, v);
    }
    return fmi2OK;
}

static fmi2Status get_ints(ModelInstance *self, const fmi2ValueReference vr[], size_t nvr, int value[],
                           VariableType type, const char *function)
{
    size_t i;
    if (!allowed(self, function, ST_READABLE)) return fmi2Error;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    if (!refresh(self)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const VariableInfo *v = lookup(self, vr[i], type, function);
        if (!v) return fmi2Error;
        value[i] = *(int *)address(self, v);
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    return get_ints(c, vr, nvr, value, VAR_INTEGER, "fmi2GetInteger");
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    return get_ints(c, vr, nvr, value, VAR_BOOLEAN, "fmi2GetBoolean");
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    ModelInstance *self = c;
    (void)value;
    if (!allowed(self, "fmi2GetString", ST_READABLE)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    model_error(self, "fmi2GetString: unknown value reference %u (this FMU has no strings)", (unsigned)vr[0]);
    return fmi2Error;
}

/* Setters check every value before writing any, so a rejected call changes nothing. */
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    ModelInstance *self = c;
    size_t i;
    if (!allowed(self, "fmi2SetReal", ST_SETTABLE)) return fmi2Error;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const VariableInfo *v = lookup(self, vr[i], VAR_REAL, "fmi2SetReal");
        if (!v || !settable(self, v, value[i])) return fmi2Error;
    }
    for (i = 0; i < nvr; i++)
        *(double *)address(self, &MODEL_VARIABLE_TABLE[vr[i] - 1]) = value[i];
    self->outputs_stale = 1;
    return fmi2OK;
}

static fmi2Status set_ints(ModelInstance *self, const fmi2ValueReference vr[], size_t nvr, const int value[],
                           VariableType type, const char *function)
{
    size_t i;
    if (!allowed(self, function, ST_SETTABLE)) return fmi2Error;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const VariableInfo *v = lookup(self, vr[i], type, function);
        if (!v || !settable(self, v, (double)value[i])) return fmi2Error;
    }
    for (i = 0; i < nvr; i++)
        *(int *)address(self, &MODEL_VARIABLE_TABLE[vr[i] - 1]) = type == VAR_BOOLEAN ? value[i] != 0 : value[i];
    self->outputs_stale = 1;
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    return set_ints(c, vr, nvr, value, VAR_INTEGER, "fmi2SetInteger");
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    return set_ints(c, vr, nvr, value, VAR_BOOLEAN, "fmi2SetBoolean");
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    ModelInstance *self = c;
    (void)value;
    if (!allowed(self, "fmi2SetString", ST_SETTABLE)) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    model_error(self, "fmi2SetString: unknown value reference %u (this FMU has no strings)", (unsigned)vr[0]);
    return fmi2Error;
}

/* ---- stepping ----------------------------------------------------------------- */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    ModelInstance *self = c;
    double t = currentCommunicationPoint, h = communicationStepSize;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!allowed(self, "fmi2DoStep", ST_STEP_COMPLETE)) return fmi2Error;
    if (!isfinite(h) || h <= 0.0) {
        model_error(self, "fmi2DoStep: communication step size %g must be positive", h);
        return fmi2Error;
    }
    /* Masters that count time in integer ticks and ones that add floats must both pass. */
    if (!isfinite(t) || fabs(t - self->time) > 1e-9 * fmax(1.0, fabs(t))) {
        model_error(self, "fmi2DoStep: communication point %.17g s does not match the FMU time %.17g s",
                    t, self->time);
        return fmi2Error;
    }
    self->time = t;
    if (!refresh(self)) return fmi2Error;
    if (model_step(self, &self->m, t, h)) {
        self->state = ST_ERROR;
        return fmi2Error;
    }
    self->time = t + h;
    self->outputs_stale = 1;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    ModelInstance *self = c;
    if (!self) return fmi2Error;
    model_error(self, "fmi2CancelStep: steps are never asynchronous");
    return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    ModelInstance *self = c;
    (void)vr; (void)nvr; (void)order; (void)value;
    if (!self) return fmi2Error;
    model_error(self, "fmi2SetRealInputDerivatives: inputs are held, not interpolated");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    ModelInstance *self = c;
    (void)vr; (void)nvr; (void)order; (void)value;
    if (!self) return fmi2Error;
    model_error(self, "fmi2GetRealOutputDerivatives: output derivatives are not provided");
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    ModelInstance *self = c;
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    if (!self) return fmi2Error;
    model_error(self, "fmi2GetDirectionalDerivative is not provided");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    ModelInstance *self = c;
    if (!self || !value || s != fmi2LastSuccessfulTime) return fmi2Discard;
    *value = self->time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}

/* ---- FMU state ------------------------------------------------------------------ */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    ModelInstance *self = c;
    Snapshot *snap;
    if (!allowed(self, "fmi2GetFMUstate", ST_ANY) || !FMUstate) return fmi2Error;
    snap = *FMUstate ? (Snapshot *)*FMUstate : malloc(sizeof *snap);
    if (!snap) return fmi2Error;
    snap->magic = SNAPSHOT_MAGIC;
    snap->size = sizeof *snap;
    snap->state = self->state;
    snap->time = self->time;
    snap->outputs_stale = self->outputs_stale;
    snap->m = self->m;
    *FMUstate = snap;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    ModelInstance *self = c;
    const Snapshot *snap = FMUstate;
    if (!allowed(self, "fmi2SetFMUstate", ST_ANY)) return fmi2Error;
    if (!snap || snap->magic != SNAPSHOT_MAGIC || snap->size != sizeof *snap) {
        model_error(self, "fmi2SetFMUstate: not a state of this FMU");
        return fmi2Error;
    }
    self->state = snap->state;
    self->time = snap->time;
    self->outputs_stale = snap->outputs_stale;
    self->m = snap->m;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    (void)c;
    if (FMUstate) {
        free(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    (void)c;
    (void)FMUstate;
    if (!size) return fmi2Error;
    *size = sizeof(Snapshot);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    ModelInstance *self = c;
    if (!self || !FMUstate || size < sizeof(Snapshot)) {
        model_error(self, "fmi2SerializeFMUstate: buffer of %lu bytes is too small", (unsigned long)size);
        return fmi2Error;
    }
    memcpy(serializedState, FMUstate, sizeof(Snapshot));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    ModelInstance *self = c;
    Snapshot *snap;
    if (!self || !FMUstate || size != sizeof(Snapshot)) {
        model_error(self, "fmi2DeSerializeFMUstate: %lu bytes is not a state of this FMU", (unsigned long)size);
        return fmi2Error;
    }
    snap = malloc(sizeof *snap);
    if (!snap) return fmi2Error;
    memcpy(snap, serializedState, sizeof *snap);
    if (snap->magic != SNAPSHOT_MAGIC || snap->size != sizeof *snap) {
        free(snap);
        model_error(self, "fmi2DeSerializeFMUstate: not a state of this FMU");
        return fmi2Error;
    }
    *FMUstate = snap;
    return fmi2OK;
}
