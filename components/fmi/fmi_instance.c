/* The FMI-version-independent core of an instance: see fmi_instance.h. */
#include <math.h>
#include <stddef.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi_instance.h"

/* ---- the state machine ------------------------------------------------------- */

#define ST_ANY (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE | ST_TERMINATED | ST_ERROR)
#define ST_READABLE (ST_INIT_MODE | ST_STEP_COMPLETE | ST_TERMINATED | ST_ERROR)
#define ST_SETTABLE (ST_INSTANTIATED | ST_INIT_MODE | ST_STEP_COMPLETE)

/* In which states each operation is allowed: the whole FMI state machine in one table. */
static const int ALLOWED_STATES[N_OPERATIONS] = {
    [OP_SET_DEBUG_LOGGING] = ST_ANY,
    [OP_SETUP_EXPERIMENT] = ST_INSTANTIATED,
    [OP_ENTER_INITIALIZATION] = ST_INSTANTIATED,
    [OP_EXIT_INITIALIZATION] = ST_INIT_MODE,
    [OP_GET] = ST_READABLE,
    [OP_SET] = ST_SETTABLE,
    [OP_SET_PARAMETER] = ST_INSTANTIATED | ST_INIT_MODE,
    [OP_COMPUTE_OUTPUTS] = ST_INIT_MODE | ST_STEP_COMPLETE,
    [OP_DO_STEP] = ST_STEP_COMPLETE,
    [OP_TERMINATE] = ST_STEP_COMPLETE | ST_ERROR,
    [OP_RESET] = ST_ANY,
    [OP_GET_STATE] = ST_ANY,
    [OP_SET_STATE] = ST_ANY,
};

/* Does the table allow `op` in the instance's state? (No report: see instance_allowed.) */
static int in_state_for(const ModelInstance *self, Operation op)
{
    return (self->state & ALLOWED_STATES[op]) != 0;
}

/* An FMU state: the whole instance but its name and callbacks, behind a 16-byte header. The
 * in-memory state (fmi2GetFMUstate / fmi3GetFMUState) and its serialized form are the same bytes:
 *   bytes 0-3   magic: FNV-1a of this binary's instantiation token, so each FMU (and each version of
 *               its variable table) has its own, and a Camera state is refused by a Plant
 *   bytes 4-7   CRC-32 (IEEE, as zlib.crc32) of every byte from 16 on
 *   bytes 8-11  the size of the whole state, 12-15 the format (SNAPSHOT_FORMAT)
 * The checksum catches damage, not intent: whoever knows the format can forge it, so a state is
 * also checked value by value (snapshot_valid) before it replaces the instance's. */
#define SNAPSHOT_FORMAT 1u
typedef struct {
    unsigned int magic;
    unsigned int checksum;
    unsigned int size;
    unsigned int format;
    State state;
    double time;
    int outputs_stale;
    ModelData m;
} Snapshot;

#define SNAPSHOT_BODY offsetof(Snapshot, state)

/* The header is 16 bytes wherever this compiles (docs/fmus.md describes it so). */
typedef char snapshot_header_is_16_bytes[SNAPSHOT_BODY == 16 ? 1 : -1];

/* ---- logging ------------------------------------------------------------ */

static void emit(ModelInstance *self, int status, const char *category, const char *format, va_list args)
{
    char text[1024];
    if (!self || !self->sink) return;
    vsnprintf(text, sizeof text, format, args);
    self->sink(self, status, category, text);
}

void instance_log(ModelInstance *self, int status, const char *category, const char *format, ...)
{
    va_list args;
    va_start(args, format);
    emit(self, status, category, format, args);
    va_end(args);
}

void model_error(ModelInstance *self, const char *format, ...)
{
    va_list args;
    va_start(args, format);
    emit(self, LOG_ERROR, "logStatusError", format, args);
    va_end(args);
}

void model_warning(ModelInstance *self, const char *format, ...)
{
    va_list args;
    va_start(args, format);
    emit(self, LOG_WARNING, "logStatusWarning", format, args);
    va_end(args);
}

void model_event(ModelInstance *self, const char *format, ...)
{
    va_list args;
    if (!self || !self->logging_on || !self->log_events) return;
    va_start(args, format);
    emit(self, LOG_OK, "logEvents", format, args);
    va_end(args);
}

int instance_set_debug_logging(ModelInstance *self, const char *function, int on, size_t n_categories,
                               const char *const categories[])
{
    size_t i;
    if (!instance_allowed(self, OP_SET_DEBUG_LOGGING, function)) return 0;
    if (n_categories > 0 && !categories) {
        model_error(self, "%s: null category array", function);
        return 0;
    }
    for (i = 0; i < n_categories; i++) {
        const char *c = categories[i];
        if (!c || (strcmp(c, "logEvents") != 0 && strcmp(c, "logStatusWarning") != 0 &&
                   strcmp(c, "logStatusError") != 0)) {
            model_error(self, "%s: unknown log category '%s' (logEvents, logStatusWarning, logStatusError)",
                        function, c ? c : "(null)");
            return 0;
        }
    }
    self->logging_on = on;
    if (n_categories == 0) self->log_events = on;
    for (i = 0; i < n_categories; i++)
        if (strcmp(categories[i], "logEvents") == 0) self->log_events = on;
    return 1;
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

int instance_allowed(ModelInstance *self, Operation op, const char *function)
{
    if (!self) return 0;
    if (in_state_for(self, op)) return 1;
    model_error(self, "%s is not allowed in state '%s'", function, state_name(self->state));
    return 0;
}

void instance_refuse(ModelInstance *self, const char *function, const char *reason)
{
    model_error(self, "%s: %s", function, reason);
}

/* ---- instance life cycle ---------------------------------------------------- */

ModelInstance *instance_new(const char *name, const char *const *type_names, LogSink sink,
                            AnyFunction importer_logger, void *environment, int logging_on)
{
    ModelInstance *self;
    size_t n;
    if (!name) return NULL;
    self = calloc(1, sizeof *self);
    if (!self) return NULL;
    n = strlen(name);
    self->name = malloc(n + 1);   /* not strdup: undeclared under -std=c99 */
    if (!self->name) {
        free(self);
        return NULL;
    }
    memcpy(self->name, name, n + 1);
    self->type_names = type_names;
    self->sink = sink;
    self->importer_logger = importer_logger;
    self->environment = environment;
    self->logging_on = logging_on;
    self->log_events = logging_on;
    return self;
}

int instance_start(ModelInstance *self, const char *token)
{
    if (!token || strcmp(token, INSTANTIATION_TOKEN) != 0) {
        model_error(self, "instantiation token %s does not match this binary's %s", token ? token : "(null)",
                    INSTANTIATION_TOKEN);
        instance_free(self);
        return 0;
    }
    model_set_start_values(&self->m);
    self->state = ST_INSTANTIATED;
    self->outputs_stale = 1;
    model_event(self, "instantiated with the start values of %lu variables", (unsigned long)MODEL_N_VARIABLES);
    return 1;
}

void instance_free(ModelInstance *self)
{
    if (!self) return;
    free(self->name);
    free(self);
}

int instance_setup(ModelInstance *self, const char *function, double start, int stop_defined, double stop)
{
    if (!instance_allowed(self, OP_SETUP_EXPERIMENT, function)) return 0;
    if (!isfinite(start) || (stop_defined && !(stop >= start))) {
        model_error(self, "%s: start time %g / stop time %g are not valid", function, start, stop);
        return 0;
    }
    self->time = start;
    return 1;
}

int instance_enter_initialization(ModelInstance *self, const char *function)
{
    if (!instance_allowed(self, OP_ENTER_INITIALIZATION, function)) return 0;
    self->state = ST_INIT_MODE;
    self->outputs_stale = 1;
    return 1;
}

int instance_exit_initialization(ModelInstance *self, const char *function)
{
    if (!instance_allowed(self, OP_EXIT_INITIALIZATION, function)) return 0;
    if (model_initialize(self, &self->m, self->time)) {
        self->state = ST_ERROR;
        return 0;
    }
    self->state = ST_STEP_COMPLETE;
    self->outputs_stale = 1;
    model_event(self, "%s: initialized at t = %.17g s", function, self->time);
    return 1;
}

/* ---- variable table ------------------------------------------------------- */

const VariableInfo *instance_variable(ModelInstance *self, unsigned int vr, VariableType type,
                                      const char *function)
{
    const VariableInfo *v;
    if (vr < 1 || vr > MODEL_N_VARIABLES) {
        model_error(self, "%s: unknown value reference %u", function, vr);
        return NULL;
    }
    v = &MODEL_VARIABLE_TABLE[vr - 1];
    if (v->type != type) {
        model_error(self, "%s: variable %s (value reference %u) is of type %s", function, v->name, vr,
                    self->type_names[v->type]);
        return NULL;
    }
    return v;
}

void *instance_value(ModelInstance *self, const VariableInfo *v)
{
    return (char *)&self->m + v->offset;
}

/* Is `value` finite and within the table's bounds for `v`? Reports when not, `context` first. */
static int in_range(ModelInstance *self, const VariableInfo *v, double value, const char *context)
{
    if (!isfinite(value)) {
        model_error(self, "%s%s = %g is not a finite number", context, v->name, value);
        return 0;
    }
    if ((v->low_kind == BOUND_INCLUSIVE && value < v->low) ||
        (v->low_kind == BOUND_EXCLUSIVE && value <= v->low)) {
        model_error(self, "%s%s = %.17g is out of range: it must be %s %.17g", context, v->name, value,
                    v->low_kind == BOUND_INCLUSIVE ? ">=" : ">", v->low);
        return 0;
    }
    if (v->high_kind != BOUND_NONE && value > v->high) {
        model_error(self, "%s%s = %.17g is out of range: it must be <= %.17g", context, v->name, value, v->high);
        return 0;
    }
    return 1;
}

int instance_settable(ModelInstance *self, const VariableInfo *v, double value)
{
    if (v->causality == CAUSALITY_OUTPUT || v->causality == CAUSALITY_LOCAL) {
        model_error(self, "%s is calculated by the FMU and cannot be set", v->name);
        return 0;
    }
    if (v->causality == CAUSALITY_PARAMETER && !in_state_for(self, OP_SET_PARAMETER)) {
        model_error(self, "parameter %s is fixed after initialization", v->name);
        return 0;
    }
    return in_range(self, v, value, "");
}

void instance_touched(ModelInstance *self)
{
    self->outputs_stale = 1;
}

/* Bring outputs and locals up to date; on failure the instance enters the error state. */
static int refresh(ModelInstance *self)
{
    size_t i;
    int failed = 0;
    if (!self->outputs_stale || !in_state_for(self, OP_COMPUTE_OUTPUTS)) return 1;
    if (self->state == ST_INIT_MODE) failed = model_initialize(self, &self->m, self->time);
    if (!failed) failed = model_outputs(self, &self->m, self->time);
    for (i = 0; !failed && i < MODEL_N_VARIABLES; i++) {
        const VariableInfo *v = &MODEL_VARIABLE_TABLE[i];
        if (v->type == VAR_REAL && (v->causality == CAUSALITY_OUTPUT || v->causality == CAUSALITY_LOCAL)) {
            double value = *(double *)instance_value(self, v);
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

int instance_begin_get(ModelInstance *self, const char *function, size_t nvr, const void *vr, const void *values)
{
    if (!instance_allowed(self, OP_GET, function)) return 0;
    if (nvr > 0 && (!vr || !values)) {
        model_error(self, "%s: null value-reference or value array", function);
        return 0;
    }
    return refresh(self);
}

int instance_begin_set(ModelInstance *self, const char *function, size_t nvr, const void *vr, const void *values)
{
    if (!instance_allowed(self, OP_SET, function)) return 0;
    if (nvr > 0 && (!vr || !values)) {
        model_error(self, "%s: null value-reference or value array", function);
        return 0;
    }
    return 1;
}

int instance_terminate(ModelInstance *self, const char *function)
{
    if (!instance_allowed(self, OP_TERMINATE, function)) return 0;
    /* importers read final values after terminating: bring them up to date first */
    if (self->state == ST_STEP_COMPLETE && !refresh(self)) return 0;
    self->state = ST_TERMINATED;
    model_event(self, "%s: terminated at t = %.17g s", function, self->time);
    return 1;
}

int instance_reset(ModelInstance *self, const char *function)
{
    if (!instance_allowed(self, OP_RESET, function)) return 0;
    memset(&self->m, 0, sizeof self->m);
    model_set_start_values(&self->m);
    self->time = 0.0;
    self->state = ST_INSTANTIATED;
    self->outputs_stale = 1;
    model_event(self, "%s: back to the start values; model_initialize runs again on leaving initialization",
                function);
    return 1;
}

/* ---- stepping ----------------------------------------------------------------- */

int instance_do_step(ModelInstance *self, const char *function, double t, double h)
{
    if (!instance_allowed(self, OP_DO_STEP, function)) return 0;
    if (!isfinite(h) || h <= 0.0) {
        model_error(self, "%s: communication step size %g must be positive", function, h);
        return 0;
    }
    /* Masters that count time in integer ticks and ones that add floats must both pass. */
    if (!isfinite(t) || fabs(t - self->time) > 1e-9 * fmax(1.0, fabs(t))) {
        model_error(self, "%s: communication point %.17g s does not match the FMU time %.17g s", function, t,
                    self->time);
        return 0;
    }
    self->time = t;
    if (!refresh(self)) return 0;
    if (model_step(self, &self->m, t, h)) {
        self->state = ST_ERROR;
        return 0;
    }
    self->time = t + h;
    self->outputs_stale = 1;
    return 1;
}

/* ---- FMU state ------------------------------------------------------------------ */

/* FNV-1a (32 bit) of the instantiation token: this FMU's state magic. */
static unsigned int state_magic(void)
{
    const char *p;
    unsigned int h = 2166136261u;
    for (p = INSTANTIATION_TOKEN; *p; p++) h = (h ^ (unsigned char)*p) * 16777619u;
    return h;
}

/* CRC-32 (IEEE 802.3, reflected, as zlib.crc32) of the state's bytes after the header. */
static unsigned int snapshot_checksum(const Snapshot *snap)
{
    const unsigned char *p = (const unsigned char *)snap + SNAPSHOT_BODY;
    size_t i, n = sizeof *snap - SNAPSHOT_BODY;
    unsigned int crc = 0xFFFFFFFFu;
    int k;
    for (i = 0; i < n; i++) {
        crc ^= p[i];
        for (k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

/* May `snap` replace the instance's state? The header (magic, size, format, checksum), then what the
 * layer knows: the instance state, time, and every parameter and input within its table bounds, every
 * Boolean 0 or 1 (the checks fmi2Set* / fmi3Set* make); then the model's own consistency checks
 * (model_check_state: delay-line indices, counters). Reports the first problem; changes nothing. */
static int snapshot_valid(ModelInstance *self, const char *function, const Snapshot *snap)
{
    char context[128];
    size_t i;
    if (snap->magic != state_magic() || snap->size != sizeof *snap || snap->format != SNAPSHOT_FORMAT) {
        model_error(self, "%s: not a state of this FMU (magic 0x%08x, %lu bytes, format %u): wrong magic number, size "
                    "or format", function, state_magic(), (unsigned long)sizeof *snap, SNAPSHOT_FORMAT);
        return 0;
    }
    if (snap->checksum != snapshot_checksum(snap)) {
        model_error(self, "%s: the state's checksum does not match its contents: it was damaged or edited", function);
        return 0;
    }
    if (snap->state != ST_INSTANTIATED && snap->state != ST_INIT_MODE && snap->state != ST_STEP_COMPLETE &&
        snap->state != ST_TERMINATED && snap->state != ST_ERROR) {
        model_error(self, "%s: the state's instance state %d is not one of the FMI states", function, (int)snap->state);
        return 0;
    }
    if (!isfinite(snap->time) || (snap->outputs_stale != 0 && snap->outputs_stale != 1)) {
        model_error(self, "%s: the state's time %g s or its output flag %d is not valid", function, snap->time,
                    snap->outputs_stale);
        return 0;
    }
    snprintf(context, sizeof context, "%s: in the state, ", function);
    for (i = 0; i < MODEL_N_VARIABLES; i++) {
        const VariableInfo *v = &MODEL_VARIABLE_TABLE[i];
        const void *at = (const char *)&snap->m + v->offset;
        const double value = v->type == VAR_REAL ? *(const double *)at : (double)*(const int *)at;
        if (v->type == VAR_BOOLEAN && value != 0.0 && value != 1.0) {
            model_error(self, "%s%s = %g is not a Boolean (0 or 1)", context, v->name, value);
            return 0;
        }
        if ((v->causality == CAUSALITY_PARAMETER || v->causality == CAUSALITY_INPUT) && !in_range(self, v, value, context))
            return 0;
    }
    if (model_check_state(self, &snap->m)) {
        model_error(self, "%s: the state is not consistent (see above)", function);
        return 0;
    }
    return 1;
}

int instance_get_state(ModelInstance *self, const char *function, void **state)
{
    Snapshot *snap;
    if (!instance_allowed(self, OP_GET_STATE, function) || !state) return 0;
    snap = *state ? (Snapshot *)*state : malloc(sizeof *snap);
    if (!snap) return 0;
    memset(snap, 0, sizeof *snap);   /* padding too: the checksum covers every byte */
    snap->magic = state_magic();
    snap->size = sizeof *snap;
    snap->format = SNAPSHOT_FORMAT;
    snap->state = self->state;
    snap->time = self->time;
    snap->outputs_stale = self->outputs_stale;
    memcpy(&snap->m, &self->m, sizeof snap->m);
    snap->checksum = snapshot_checksum(snap);
    *state = snap;
    return 1;
}

int instance_set_state(ModelInstance *self, const char *function, const void *state)
{
    const Snapshot *snap = state;
    if (!instance_allowed(self, OP_SET_STATE, function)) return 0;
    if (!snap) {
        model_error(self, "%s: no FMU state (null)", function);
        return 0;
    }
    if (!snapshot_valid(self, function, snap)) return 0;
    self->state = snap->state;
    self->time = snap->time;
    self->outputs_stale = snap->outputs_stale;
    memcpy(&self->m, &snap->m, sizeof self->m);
    return 1;
}

void instance_free_state(void **state)
{
    if (state) {
        free(*state);
        *state = NULL;
    }
}

size_t instance_state_size(void)
{
    return sizeof(Snapshot);
}

int instance_serialize_state(ModelInstance *self, const char *function, const void *state, void *bytes,
                             size_t size)
{
    if (!self || !state || !bytes || size < sizeof(Snapshot)) {
        model_error(self, "%s: buffer of %lu bytes is too small", function, (unsigned long)size);
        return 0;
    }
    memcpy(bytes, state, sizeof(Snapshot));
    return 1;
}

int instance_deserialize_state(ModelInstance *self, const char *function, const void *bytes, size_t size,
                               void **state)
{
    Snapshot *snap;
    if (!self || !state || !bytes || size != sizeof(Snapshot)) {
        model_error(self, "%s: %lu bytes is not a state of this FMU (%lu bytes)", function, (unsigned long)size,
                    (unsigned long)sizeof(Snapshot));
        return 0;
    }
    snap = malloc(sizeof *snap);   /* copied first: `bytes` need not be aligned for a Snapshot */
    if (!snap) return 0;
    memcpy(snap, bytes, sizeof *snap);
    if (!snapshot_valid(self, function, snap)) {
        free(snap);
        return 0;
    }
    *state = snap;
    return 1;
}
