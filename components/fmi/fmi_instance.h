/* The FMI-version-independent core of an FMU instance, shared by the FMI 2.0
 * layer (fmi2_wrapper.c) and the FMI 3.0 layer (fmi3_wrapper.c).
 *
 * It owns what both versions mean the same way: the state machine (one table of
 * allowed states per operation, ALLOWED_STATES in fmi_instance.c, checked in one
 * function, instance_allowed), debug logging by category, value-reference lookup,
 * range and finiteness checks from the generated variable table, lazy output
 * evaluation with the finite-output check, stepping and FMU-state snapshots.
 * The version layers only translate their calling conventions to these calls.
 * Models never include this header. */
#ifndef FMI_INSTANCE_H
#define FMI_INSTANCE_H

#include <stddef.h>

#include "fmi_model.h"

typedef enum {
    ST_INSTANTIATED = 1 << 0,
    ST_INIT_MODE = 1 << 1,
    ST_STEP_COMPLETE = 1 << 2,   /* FMI 3: step mode */
    ST_TERMINATED = 1 << 3,
    ST_ERROR = 1 << 4
} State;

/* What an importer's call asks of the instance. Each FMI function maps to one operation;
 * the states each operation is allowed in are one table, ALLOWED_STATES (fmi_instance.c). */
typedef enum {
    OP_SET_DEBUG_LOGGING,
    OP_SETUP_EXPERIMENT,      /* FMI 2 fmi2SetupExperiment, FMI 3 part of fmi3EnterInitializationMode */
    OP_ENTER_INITIALIZATION,
    OP_EXIT_INITIALIZATION,
    OP_GET,                   /* every getter */
    OP_SET,                   /* every setter */
    OP_SET_PARAMETER,         /* a setter writing a parameter (refused later, once initialized) */
    OP_COMPUTE_OUTPUTS,       /* outputs are computed (lazily, by getters and steps) */
    OP_DO_STEP,
    OP_TERMINATE,
    OP_RESET,
    OP_GET_STATE,
    OP_SET_STATE,
    N_OPERATIONS
} Operation;

/* Status levels of a log message; FMI 2 and FMI 3 number them alike. */
enum { LOG_OK = 0, LOG_WARNING = 1, LOG_ERROR = 3 };

/* Any function pointer; the version layer casts its importer's logger back. */
typedef void (*AnyFunction)(void);

/* Delivers one formatted message to the importer in the version's convention. */
typedef void (*LogSink)(ModelInstance *self, int status, const char *category, const char *message);

struct ModelInstance {
    char *name;
    LogSink sink;
    AnyFunction importer_logger;   /* the importer's callback, as the sink expects it */
    void *environment;             /* the importer's pointer passed back with each message */
    int logging_on;                /* debug logging (fmi2SetDebugLogging / fmi3SetDebugLogging) */
    int log_events;                /* category logEvents enabled; messages go out only with logging_on */
    const char *const *type_names; /* the version's names of VAR_REAL, VAR_INTEGER, VAR_BOOLEAN */
    State state;
    double time;                   /* s */
    int outputs_stale;             /* an input, parameter or the state changed since outputs were computed */
    ModelData m;
};

/* Allocate an instance named `name` that reports through `sink`. NULL when
 * out of memory or without a name. */
ModelInstance *instance_new(const char *name, const char *const *type_names, LogSink sink,
                            AnyFunction importer_logger, void *environment, int logging_on);

/* Check the importer's instantiation token against this binary's and enter
 * the instantiated state with the start values. On failure (reported) the
 * instance is freed and 0 returned. */
int instance_start(ModelInstance *self, const char *token);

void instance_free(ModelInstance *self);

void instance_log(ModelInstance *self, int status, const char *category, const char *format, ...);

/* Is `op` (called as `function`) allowed in the instance's state? Reports when not. The one
 * check of the state machine: every FMI function passes through it. */
int instance_allowed(ModelInstance *self, Operation op, const char *function);

/* fmi2SetDebugLogging / fmi3SetDebugLogging: no categories means all (logEvents); listed ones
 * are switched to `on`. Errors and warnings are always reported, whatever the setting. */
int instance_set_debug_logging(ModelInstance *self, const char *function, int on, size_t n_categories,
                               const char *const categories[]);

/* The variable behind value reference `vr` if it has `type`; reports and
 * returns NULL otherwise. */
const VariableInfo *instance_variable(ModelInstance *self, unsigned int vr, VariableType type,
                                      const char *function);

/* Where the value of `v` lives in the instance. */
void *instance_value(ModelInstance *self, const VariableInfo *v);

/* May `v` be set now to `value` (finite, in range, settable in this state)? Reports when not. */
int instance_settable(ModelInstance *self, const VariableInfo *v, double value);

/* A setter changed values: outputs are recomputed at the next read. */
void instance_touched(ModelInstance *self);

/* The common head of every getter: state, argument and output refresh checks. */
int instance_begin_get(ModelInstance *self, const char *function, size_t nvr, const void *vr, const void *values);

/* The common head of every setter: state and argument checks. */
int instance_begin_set(ModelInstance *self, const char *function, size_t nvr, const void *vr, const void *values);

/* Life cycle; each returns 1 on success, 0 after reporting the reason. */
int instance_setup(ModelInstance *self, const char *function, double start, int stop_defined, double stop);
int instance_enter_initialization(ModelInstance *self, const char *function);
int instance_exit_initialization(ModelInstance *self, const char *function);
int instance_terminate(ModelInstance *self, const char *function);
int instance_reset(ModelInstance *self, const char *function);

/* One communication step from t over h (both s). */
int instance_do_step(ModelInstance *self, const char *function, double t, double h);

/* Refuse a function this FMU does not provide, saying why. */
void instance_refuse(ModelInstance *self, const char *function, const char *reason);

/* FMU states: a copy of everything but the name and the importer's callbacks, behind a header with
 * this FMU's magic and a CRC-32 (layout: fmi_instance.c, docs/fmus.md). Set and deserialize check
 * a state first (header, checksum, every parameter and input against the table, model_check_state)
 * and refuse a bad one with a message, leaving the instance as it was. */
int instance_get_state(ModelInstance *self, const char *function, void **state);
int instance_set_state(ModelInstance *self, const char *function, const void *state);
void instance_free_state(void **state);
size_t instance_state_size(void);
int instance_serialize_state(ModelInstance *self, const char *function, const void *state, void *bytes,
                             size_t size);
int instance_deserialize_state(ModelInstance *self, const char *function, const void *bytes, size_t size,
                               void **state);

#endif
