/* The project's FMI 2.0 co-simulation layer, shared by every component.
 *
 * It translates FMI 2.0's calling conventions to the version-independent
 * instance core (fmi_instance.c: state machine, checks, logging, lazy outputs,
 * FMU states). The physics lives in each component's model.c. */

#include "fmi2Functions.h"
#include "fmi_instance.h"

#define STATUS(ok) ((ok) ? fmi2OK : fmi2Error)

static const char *const TYPE_NAMES[] = {"Real", "Integer", "Boolean"};

/* FMI 2.0's logger takes `message` as a printf format: escape '%' so importers
 * that format it print the text as is. */
static void fmi2_sink(ModelInstance *self, int status, const char *category, const char *text)
{
    char message[2048];
    size_t i, n = 0;
    fmi2CallbackLogger logger = (fmi2CallbackLogger)self->importer_logger;
    if (!logger) return;
    for (i = 0; text[i] && n + 2 < sizeof message; i++) {
        if (text[i] == '%') message[n++] = '%';
        message[n++] = text[i];
    }
    message[n] = '\0';
    logger(self->environment, self->name, (fmi2Status)status, category, message);
}

/* ---- instance life cycle ---------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    ModelInstance *self;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions) return NULL;
    self = instance_new(instanceName, TYPE_NAMES, fmi2_sink, (AnyFunction)functions->logger,
                        functions->componentEnvironment, loggingOn);
    if (!self) return NULL;
    if (fmuType != fmi2CoSimulation) {
        model_error(self, "%s supports co-simulation only", instanceName);
        instance_free(self);
        return NULL;
    }
    return instance_start(self, fmuGUID) ? self : NULL;
}

void fmi2FreeInstance(fmi2Component c) { instance_free(c); }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    return STATUS(instance_set_debug_logging(c, "fmi2SetDebugLogging", loggingOn, nCategories, categories));
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    (void)toleranceDefined;
    (void)tolerance;
    return STATUS(instance_setup(c, "fmi2SetupExperiment", startTime, stopTimeDefined, stopTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    return STATUS(instance_enter_initialization(c, "fmi2EnterInitializationMode"));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    return STATUS(instance_exit_initialization(c, "fmi2ExitInitializationMode"));
}

fmi2Status fmi2Terminate(fmi2Component c) { return STATUS(instance_terminate(c, "fmi2Terminate")); }

fmi2Status fmi2Reset(fmi2Component c) { return STATUS(instance_reset(c, "fmi2Reset")); }

/* ---- get and set ------------------------------------------------------------ */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    ModelInstance *self = c;
    size_t i;
    if (!instance_begin_get(self, "fmi2GetReal", nvr, vr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const VariableInfo *v = instance_variable(self, vr[i], VAR_REAL, "fmi2GetReal");
        if (!v) return fmi2Error;
        value[i] = *(double *)instance_value(self, v);
    }
    return fmi2OK;
}

/* Integer and Boolean variables are C ints in ModelData, as fmi2Integer and fmi2Boolean are. */
static fmi2Status get_ints(ModelInstance *self, const fmi2ValueReference vr[], size_t nvr, int value[],
                           VariableType type, const char *function)
{
    size_t i;
    if (!instance_begin_get(self, function, nvr, vr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const VariableInfo *v = instance_variable(self, vr[i], type, function);
        if (!v) return fmi2Error;
        value[i] = *(int *)instance_value(self, v);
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
    if (!instance_allowed(self, OP_GET, "fmi2GetString")) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    model_error(self, "fmi2GetString: unknown value reference %u (this FMU has no strings)", (unsigned)vr[0]);
    return fmi2Error;
}

/* Setters check every value before writing any, so a rejected call changes nothing. */
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    ModelInstance *self = c;
    size_t i;
    if (!instance_begin_set(self, "fmi2SetReal", nvr, vr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const VariableInfo *v = instance_variable(self, vr[i], VAR_REAL, "fmi2SetReal");
        if (!v || !instance_settable(self, v, value[i])) return fmi2Error;
    }
    for (i = 0; i < nvr; i++)
        *(double *)instance_value(self, &MODEL_VARIABLE_TABLE[vr[i] - 1]) = value[i];
    instance_touched(self);
    return fmi2OK;
}

static fmi2Status set_ints(ModelInstance *self, const fmi2ValueReference vr[], size_t nvr, const int value[],
                           VariableType type, const char *function)
{
    size_t i;
    if (!instance_begin_set(self, function, nvr, vr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const VariableInfo *v = instance_variable(self, vr[i], type, function);
        if (!v || !instance_settable(self, v, (double)value[i])) return fmi2Error;
    }
    for (i = 0; i < nvr; i++)
        *(int *)instance_value(self, &MODEL_VARIABLE_TABLE[vr[i] - 1]) =
            type == VAR_BOOLEAN ? value[i] != 0 : value[i];
    instance_touched(self);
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
    if (!instance_allowed(self, OP_SET, "fmi2SetString")) return fmi2Error;
    if (nvr == 0) return fmi2OK;
    model_error(self, "fmi2SetString: unknown value reference %u (this FMU has no strings)", (unsigned)vr[0]);
    return fmi2Error;
}

/* ---- stepping ----------------------------------------------------------------- */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    return STATUS(instance_do_step(c, "fmi2DoStep", currentCommunicationPoint, communicationStepSize));
}

/* Refuse a function this FMU does not provide (nothing is done, the state is unchanged). */
static fmi2Status refuse(fmi2Component c, const char *function, const char *reason)
{
    if (!c) return fmi2Error;
    instance_refuse(c, function, reason);
    return fmi2Error;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    return refuse(c, "fmi2CancelStep", "steps are never asynchronous");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return refuse(c, "fmi2SetRealInputDerivatives", "inputs are held, not interpolated");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return refuse(c, "fmi2GetRealOutputDerivatives", "output derivatives are not provided");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return refuse(c, "fmi2GetDirectionalDerivative", "not provided");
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
    return STATUS(instance_get_state(c, "fmi2GetFMUstate", FMUstate));
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    return STATUS(instance_set_state(c, "fmi2SetFMUstate", FMUstate));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    (void)c;
    instance_free_state(FMUstate);
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    (void)c;
    (void)FMUstate;
    if (!size) return fmi2Error;
    *size = instance_state_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    return STATUS(instance_serialize_state(c, "fmi2SerializeFMUstate", FMUstate, serializedState, size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    return STATUS(instance_deserialize_state(c, "fmi2DeSerializeFMUstate", serializedState, size, FMUstate));
}
