/* The compiled tick executor: runs ticks of a co-simulation planned in Python.
 *
 * Python (cosim/runtime/executor.py) builds the plan exactly as the Python master
 * (cosim/runtime/master.py) would run it: the instances with their FMI functions
 * (the addresses fmpy loaded), decimation factors, the exchange order, the
 * connections as index arrays and which instances observers want. This file only
 * executes it, chunk by chunk, with the master's semantics (docs/model.md section 6):
 *
 *   tick k at t = start + k * base, over the instances due at k (k % decimation == 0):
 *     exchange   Gauss-Seidel, or Jacobi (tick 0 always Gauss-Seidel), as in algorithm.py
 *     observe    each due, observed instance's logged values -> one row of its buffer
 *     step       each due instance from t to t + its step, if that is within the stop time
 *
 * A status worse than Warning stops at once: the plan's `failure` names the instance,
 * the call and the status, and the ticks before are complete. Nothing here allocates,
 * prints or exits; the FMUs' logger callbacks run in Python while a chunk runs.
 */

#include <stddef.h>
#include <stdint.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

#define EXPORT __attribute__((visibility("default")))

enum { VALUE_REAL = 0, VALUE_INTEGER = 1, VALUE_BOOLEAN = 2 };
enum { CALL_NONE = 0, CALL_GET_OUTPUTS = 1, CALL_GET_LOGGED = 2, CALL_SET_INPUTS = 3, CALL_DO_STEP = 4,
       CALL_PLAN = 5 };
enum { STATUS_WARNING = 1 };   /* fmi2Warning == fmi3Warning */

/* Variables of one FMI type read in one call, scattered into a row of doubles. */
typedef struct {
    int32_t type;                /* VALUE_REAL, VALUE_INTEGER or VALUE_BOOLEAN */
    int32_t n;
    const uint32_t *vrs;
    const int64_t *positions;    /* where value k goes in the row */
    void *scratch;               /* room for n values of the FMI type (8 bytes each) */
} ValueGroup;

/* The inputs of one target set from one source's last read outputs, in one call. */
typedef struct {
    int32_t source;              /* instance index */
    int32_t n;
    const int64_t *outputs;      /* positions in the source's output row */
    const uint32_t *vrs;         /* the target's input value references */
    double *values;              /* scratch: n doubles */
} Feed;

typedef struct Instance Instance;

/* The FMI version's calls, chosen once per instance by executor_prepare. */
typedef struct {
    int (*get)(const Instance *self, const ValueGroup *group, double *row);
    int (*set)(const Instance *self, const Feed *feed);
    int (*step)(const Instance *self, double t, double h);
} Calls;

struct Instance {
    void *component;
    /* FMI 2.0 functions (NULL for an FMI 3.0 instance) */
    fmi2GetRealTYPE *fmi2_get_real;
    fmi2GetIntegerTYPE *fmi2_get_integer;
    fmi2GetBooleanTYPE *fmi2_get_boolean;
    fmi2SetRealTYPE *fmi2_set_real;
    fmi2DoStepTYPE *fmi2_do_step;
    /* FMI 3.0 functions (NULL for an FMI 2.0 instance) */
    fmi3GetFloat64TYPE *fmi3_get_float64;
    fmi3GetInt32TYPE *fmi3_get_int32;
    fmi3GetBooleanTYPE *fmi3_get_boolean;
    fmi3SetFloat64TYPE *fmi3_set_float64;
    fmi3DoStepTYPE *fmi3_do_step;
    const Calls *calls;          /* set by executor_prepare */
    ValueGroup *output_groups;
    double *outputs;             /* the last read outputs: what connections deliver */
    ValueGroup *logged_groups;
    double *rows;                /* row_capacity x n_logged, filled from row 0 in each chunk */
    Feed *feeds;
    int64_t decimation;          /* steps every `decimation` ticks */
    int64_t step_ns;
    int64_t row_capacity;
    int64_t n_rows;              /* rows written in the current chunk */
    int64_t steps;               /* do_step calls that succeeded, over the run */
    int32_t fmi_version;
    int32_t observed;            /* some observer wants its logged values */
    int32_t n_output_groups;
    int32_t n_logged_groups;
    int32_t n_logged;
    int32_t n_feeds;
};

typedef struct {
    Instance *instances;
    const int32_t *order;            /* instances with feedthrough, in data-flow order */
    const int32_t *no_feedthrough;   /* the others, in declaration order */
    int64_t start_ns;
    int64_t stop_ns;
    int64_t base_step_ns;
    int64_t tick;                    /* the next tick to run; 0 is the start time */
    int64_t relay_tick;              /* an FMU message logged now is relayed after its instance's
                                        values at this tick (read by the Python logger callback) */
    int32_t n_instances;
    int32_t n_order;
    int32_t n_no_feedthrough;
    int32_t jacobi;
    /* the failure that ended executor_run with 1 */
    int32_t failed_instance;
    int32_t failed_call;             /* CALL_* */
    int32_t failed_detail;           /* the group (get) or feed (set) index */
    int32_t failed_status;
} Plan;

/* ---- time --------------------------------------------------------------------- */

/* Seconds of an integer-ns time, as the Python master passes them (t_ns / NS_PER_S):
 * (double)t_ns is exact below 2^53 ns (104 days) and the division is correctly rounded. */
EXPORT double executor_seconds(int64_t t_ns)
{
    return (double)t_ns / 1e9;
}

/* ---- FMI 2.0 ------------------------------------------------------------------ */

static int fmi2_get(const Instance *self, const ValueGroup *g, double *row)
{
    int32_t k;
    int status;
    if (g->type == VALUE_REAL) {
        fmi2Real *v = g->scratch;
        status = self->fmi2_get_real(self->component, g->vrs, (size_t)g->n, v);
        for (k = 0; status <= STATUS_WARNING && k < g->n; k++) row[g->positions[k]] = v[k];
    } else if (g->type == VALUE_INTEGER) {
        fmi2Integer *v = g->scratch;
        status = self->fmi2_get_integer(self->component, g->vrs, (size_t)g->n, v);
        for (k = 0; status <= STATUS_WARNING && k < g->n; k++) row[g->positions[k]] = (double)v[k];
    } else {
        fmi2Boolean *v = g->scratch;
        status = self->fmi2_get_boolean(self->component, g->vrs, (size_t)g->n, v);
        for (k = 0; status <= STATUS_WARNING && k < g->n; k++) row[g->positions[k]] = (double)v[k];
    }
    return status;
}

static int fmi2_set(const Instance *self, const Feed *f)
{
    return self->fmi2_set_real(self->component, f->vrs, (size_t)f->n, f->values);
}

static int fmi2_step(const Instance *self, double t, double h)
{
    return self->fmi2_do_step(self->component, t, h, fmi2True);
}

/* ---- FMI 3.0 ------------------------------------------------------------------ */

static int fmi3_get(const Instance *self, const ValueGroup *g, double *row)
{
    int32_t k;
    int status;
    size_t n = (size_t)g->n;
    if (g->type == VALUE_REAL) {
        fmi3Float64 *v = g->scratch;
        status = self->fmi3_get_float64(self->component, g->vrs, n, v, n);
        for (k = 0; status <= STATUS_WARNING && k < g->n; k++) row[g->positions[k]] = v[k];
    } else if (g->type == VALUE_INTEGER) {
        fmi3Int32 *v = g->scratch;
        status = self->fmi3_get_int32(self->component, g->vrs, n, v, n);
        for (k = 0; status <= STATUS_WARNING && k < g->n; k++) row[g->positions[k]] = (double)v[k];
    } else {
        fmi3Boolean *v = g->scratch;
        status = self->fmi3_get_boolean(self->component, g->vrs, n, v, n);
        for (k = 0; status <= STATUS_WARNING && k < g->n; k++) row[g->positions[k]] = v[k] ? 1.0 : 0.0;
    }
    return status;
}

static int fmi3_set(const Instance *self, const Feed *f)
{
    return self->fmi3_set_float64(self->component, f->vrs, (size_t)f->n, f->values, (size_t)f->n);
}

static int fmi3_step(const Instance *self, double t, double h)
{
    /* the outputs FMI 3.0 adds (event handling, early return) are not used: our FMUs have none */
    fmi3Boolean event_needed, terminate, early_return;
    fmi3Float64 last_time;
    return self->fmi3_do_step(self->component, t, h, fmi3True, &event_needed, &terminate, &early_return,
                              &last_time);
}

static const Calls FMI2_CALLS = {fmi2_get, fmi2_set, fmi2_step};
static const Calls FMI3_CALLS = {fmi3_get, fmi3_set, fmi3_step};

/* ---- one tick ------------------------------------------------------------------ */

static int fail(Plan *p, int32_t instance, int32_t call, int32_t detail, int32_t status)
{
    p->failed_instance = instance;
    p->failed_call = call;
    p->failed_detail = detail;
    p->failed_status = status;
    return 0;
}

static int is_due(const Instance *in, int64_t tick)
{
    return tick % in->decimation == 0;
}

/* Copy instance i's outputs (what its connections deliver until it is read again). */
static int read_outputs(Plan *p, int32_t i)
{
    const Instance *in = &p->instances[i];
    int32_t g;
    for (g = 0; g < in->n_output_groups; g++) {
        int status = in->calls->get(in, &in->output_groups[g], in->outputs);
        if (status > STATUS_WARNING) return fail(p, i, CALL_GET_OUTPUTS, g, status);
    }
    return 1;
}

/* Set instance i's inputs from its sources' last read outputs. */
static int write_inputs(Plan *p, int32_t i)
{
    const Instance *in = &p->instances[i];
    int32_t f, k;
    for (f = 0; f < in->n_feeds; f++) {
        const Feed *feed = &in->feeds[f];
        const double *source = p->instances[feed->source].outputs;
        int status;
        for (k = 0; k < feed->n; k++) feed->values[k] = source[feed->outputs[k]];
        status = in->calls->set(in, feed);
        if (status > STATUS_WARNING) return fail(p, i, CALL_SET_INPUTS, f, status);
    }
    return 1;
}

typedef int Exchange(Plan *p, int64_t tick);

static int gauss_seidel(Plan *p, int64_t tick)
{
    int32_t k;
    for (k = 0; k < p->n_no_feedthrough; k++) {
        int32_t i = p->no_feedthrough[k];
        if (is_due(&p->instances[i], tick) && !read_outputs(p, i)) return 0;
    }
    for (k = 0; k < p->n_order; k++) {
        int32_t i = p->order[k];
        if (is_due(&p->instances[i], tick) && (!write_inputs(p, i) || !read_outputs(p, i))) return 0;
    }
    for (k = 0; k < p->n_no_feedthrough; k++) {
        int32_t i = p->no_feedthrough[k];
        if (is_due(&p->instances[i], tick) && !write_inputs(p, i)) return 0;
    }
    return 1;
}

static int jacobi(Plan *p, int64_t tick)
{
    int32_t i;
    if (tick == 0) return gauss_seidel(p, tick);   /* consistent initial inputs, as algorithm.py */
    for (i = 0; i < p->n_instances; i++)
        if (is_due(&p->instances[i], tick) && !read_outputs(p, i)) return 0;
    for (i = 0; i < p->n_instances; i++)
        if (is_due(&p->instances[i], tick) && !write_inputs(p, i)) return 0;
    return 1;
}

static int observe(Plan *p, int64_t tick)
{
    int32_t i, g;
    for (i = 0; i < p->n_instances; i++) {
        Instance *in = &p->instances[i];
        double *row;
        if (!in->observed || !is_due(in, tick)) continue;
        if (in->n_rows >= in->row_capacity) return fail(p, i, CALL_PLAN, 0, 0);
        row = in->rows + in->n_rows * in->n_logged;
        for (g = 0; g < in->n_logged_groups; g++) {
            int status = in->calls->get(in, &in->logged_groups[g], row);
            if (status > STATUS_WARNING) return fail(p, i, CALL_GET_LOGGED, g, status);
        }
        in->n_rows++;
    }
    return 1;
}

static int step(Plan *p, int64_t tick)
{
    int64_t t = p->start_ns + tick * p->base_step_ns;
    int32_t i;
    for (i = 0; i < p->n_instances; i++) {
        Instance *in = &p->instances[i];
        int status;
        if (!is_due(in, tick) || t + in->step_ns > p->stop_ns) continue;
        /* what it logs while stepping is relayed after its values at its next point */
        p->relay_tick = tick + in->decimation;
        status = in->calls->step(in, executor_seconds(t), executor_seconds(in->step_ns));
        if (status > STATUS_WARNING) return fail(p, i, CALL_DO_STEP, 0, status);
        in->steps++;
    }
    return 1;
}

/* ---- the interface --------------------------------------------------------------- */

/* sizeof of the structures, so that the Python side can check its mirror of them. */
EXPORT size_t executor_sizeof(int32_t what)
{
    switch (what) {
    case 0: return sizeof(Plan);
    case 1: return sizeof(Instance);
    case 2: return sizeof(ValueGroup);
    case 3: return sizeof(Feed);
    default: return 0;
    }
}

/* Choose each instance's FMI calls; returns -1 if the plan can run, else the first instance
 * whose version, functions or decimation are unusable. */
EXPORT int32_t executor_prepare(Plan *p)
{
    int32_t i;
    for (i = 0; i < p->n_instances; i++) {
        Instance *in = &p->instances[i];
        if (in->decimation <= 0 || !in->component) return i;
        if (in->fmi_version == 2 && in->fmi2_get_real && in->fmi2_get_integer && in->fmi2_get_boolean &&
            in->fmi2_set_real && in->fmi2_do_step)
            in->calls = &FMI2_CALLS;
        else if (in->fmi_version == 3 && in->fmi3_get_float64 && in->fmi3_get_int32 && in->fmi3_get_boolean &&
                 in->fmi3_set_float64 && in->fmi3_do_step)
            in->calls = &FMI3_CALLS;
        else
            return i;
    }
    return -1;
}

/* Run up to n_ticks ticks from p->tick. Returns 0 when they all ran (p->tick advanced by
 * n_ticks), 1 when a call failed (p->tick is the failing tick; p->failed_* say what). Each
 * observed instance's rows of this chunk start at row 0; the failing tick has the rows
 * observed before the failure. */
EXPORT int32_t executor_run(Plan *p, int64_t n_ticks)
{
    Exchange *exchange = p->jacobi ? jacobi : gauss_seidel;
    int64_t k;
    int32_t i;
    for (i = 0; i < p->n_instances; i++) p->instances[i].n_rows = 0;
    p->failed_call = CALL_NONE;
    for (k = 0; k < n_ticks; k++) {
        int64_t tick = p->tick;
        p->relay_tick = tick;
        if (!exchange(p, tick) || !observe(p, tick) || !step(p, tick)) return 1;
        p->tick = tick + 1;
    }
    return 0;
}
