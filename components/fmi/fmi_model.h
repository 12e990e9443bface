/* The contract between the shared FMI layer (fmi2_wrapper.c) and one model.
 *
 * A model provides config.h (its ModelData struct: the generated MODEL_VARIABLES
 * plus any internal state, plain data only so that FMU states are memcpy copies)
 * and model.c with the four functions below. It never sees FMI types, states
 * or callbacks; it reports problems through model_error / model_warning and a
 * non-zero return value, and notable events through model_event (debug logging).
 * A model that integrates an ODE over the step uses the shared solver.h. */
#ifndef FMI_MODEL_H
#define FMI_MODEL_H

#include <stddef.h>
#include "config.h"

typedef enum { VAR_REAL, VAR_INTEGER, VAR_BOOLEAN } VariableType;
typedef enum { CAUSALITY_PARAMETER, CAUSALITY_INPUT, CAUSALITY_OUTPUT, CAUSALITY_LOCAL } Causality;
typedef enum { BOUND_NONE, BOUND_INCLUSIVE, BOUND_EXCLUSIVE } BoundKind;

typedef struct {
    unsigned int vr;
    const char *name;
    VariableType type;
    Causality causality;
    size_t offset;          /* byte offset of the value in ModelData */
    BoundKind low_kind;
    double low;
    BoundKind high_kind;
    double high;
} VariableInfo;

/* Generated from variables.toml (variables.c). */
extern const VariableInfo MODEL_VARIABLE_TABLE[];
extern const size_t MODEL_N_VARIABLES;
void model_set_start_values(ModelData *m);

/* Opaque handle the model passes back when it reports something. */
typedef struct ModelInstance ModelInstance;

void model_error(ModelInstance *self, const char *format, ...);
void model_warning(ModelInstance *self, const char *format, ...);

/* A notable event worth a line in a debug log (a mode chosen, a clamp starting, ...): sent in
 * category logEvents, and only while the importer has debug logging on with that category
 * enabled (fmi2SetDebugLogging / fmi3SetDebugLogging, or loggingOn at instantiation). Cheap
 * when off; never use it for errors or warnings, which are always reported. */
void model_event(ModelInstance *self, const char *format, ...);

/* Implemented by each model (model.c). Return 0 on success, non-zero after
 * reporting the reason with model_error. */

/* Parameters are set: check them together and set up the initial state.
 *
 * May run more than once per instance: the layer calls it whenever outputs are read in
 * initialization mode after a parameter or input changed, again on leaving initialization,
 * and again after fmi2Reset / fmi3Reset and a new initialization. It must therefore derive
 * the whole initial state from the parameters (and `time`) alone, overwriting every internal
 * field it relies on, so that running it twice gives the same state as running it once. */
int model_initialize(ModelInstance *self, ModelData *m, double time);

/* Compute outputs and logged locals at `time` from the state and the inputs. */
int model_outputs(ModelInstance *self, ModelData *m, double time);

/* Advance the state from `time` to `time + h`, inputs held over the step.
 * Called right after model_outputs at `time`. */
int model_step(ModelInstance *self, ModelData *m, double time, double h);

/* An FMU state (set or deserialized by the importer, possibly forged) is about to replace the
 * instance's: are the model's internal fields consistent? The layer has already checked every
 * parameter and input against its bounds in variables.toml and every Boolean for 0 or 1; the model
 * checks what only it knows (delay-line indices, counters, flags), so that no state it accepts can
 * make model_outputs or model_step index out of bounds or loop without end. Every state the model
 * itself can reach must pass. Return 0 if consistent, non-zero after reporting with model_error. */
int model_check_state(ModelInstance *self, const ModelData *m);

#endif
