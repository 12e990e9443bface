/* The project's FMI 3.0 co-simulation layer, shared by every component.
 *
 * It translates FMI 3.0's calling conventions to the same version-independent
 * instance core as the FMI 2.0 layer (fmi_instance.c), over the same model API
 * (fmi_model.h), so a component's model.c builds into both unchanged.
 *
 * Variables are scalars with the FMI 2.0 value references (1..n), so names,
 * connections and logs are the same in both versions; value reference 0 is
 * FMI 3.0's independent variable `time`. Real, Integer and Boolean become
 * fmi3Float64, fmi3Int32 and fmi3Boolean. Co-simulation only, without event
 * mode, intermediate updates or early return: the model description says so,
 * and every function of the other interfaces refuses with a message. */
#include "fmi3Functions.h"
#include "fmi_instance.h"

#define STATUS(ok) ((ok) ? fmi3OK : fmi3Error)
#define VR_TIME 0u

static const char *const TYPE_NAMES[] = {"Float64", "Int32", "Boolean"};

/* FMI 3.0's message is plain text (not a format): passed on as is. */
static void fmi3_sink(ModelInstance *self, int status, const char *category, const char *text)
{
    fmi3LogMessageCallback logger = (fmi3LogMessageCallback)self->importer_logger;
    if (logger) logger(self->environment, (fmi3Status)status, category, text);
}

static fmi3Status refuse(fmi3Instance c, const char *function, const char *reason)
{
    if (!c) return fmi3Error;
    instance_refuse(c, function, reason);
    return fmi3Error;
}

/* Getters and setters take one value per scalar value reference. */
static int counts_match(ModelInstance *self, const char *function, size_t nvr, size_t nValues)
{
    if (nvr == nValues) return 1;
    model_error(self, "%s: %lu values for %lu value references (all variables are scalars)", function,
                (unsigned long)nValues, (unsigned long)nvr);
    return 0;
}

/* ---- instance life cycle ---------------------------------------------------- */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    return STATUS(instance_set_debug_logging(c, "fmi3SetDebugLogging", loggingOn, nCategories, categories));
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    ModelInstance *self;
    (void)resourcePath;
    (void)visible;
    (void)earlyReturnAllowed;   /* steps never return early, so allowing it changes nothing */
    (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    self = instance_new(instanceName, TYPE_NAMES, fmi3_sink, (AnyFunction)logMessage, instanceEnvironment,
                        loggingOn);
    if (!self) return NULL;
    if (eventModeUsed) {
        model_error(self, "%s has no event mode (hasEventMode = false): instantiate with eventModeUsed = false",
                    instanceName);
        instance_free(self);
        return NULL;
    }
    return instance_start(self, instantiationToken) ? self : NULL;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   instanceName ? "this FMU supports co-simulation only" : "no instance name");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    return fmi3InstantiateModelExchange(instanceName, instantiationToken, resourcePath, visible, loggingOn,
                                        instanceEnvironment, logMessage);
}

void fmi3FreeInstance(fmi3Instance c) { instance_free(c); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    ModelInstance *self = c;
    (void)toleranceDefined;
    (void)tolerance;
    if (!instance_setup(self, "fmi3EnterInitializationMode", startTime, stopTimeDefined, stopTime))
        return fmi3Error;
    return STATUS(instance_enter_initialization(self, "fmi3EnterInitializationMode"));
}

/* Without event mode, leaving initialization enters step mode directly. */
fmi3Status fmi3ExitInitializationMode(fmi3Instance c)
{
    return STATUS(instance_exit_initialization(c, "fmi3ExitInitializationMode"));
}

fmi3Status fmi3EnterEventMode(fmi3Instance c)
{
    return refuse(c, "fmi3EnterEventMode", "this FMU has no event mode");
}

fmi3Status fmi3EnterStepMode(fmi3Instance c)
{
    return refuse(c, "fmi3EnterStepMode", "this FMU has no event mode; it is in step mode after initialization");
}

fmi3Status fmi3Terminate(fmi3Instance c) { return STATUS(instance_terminate(c, "fmi3Terminate")); }

fmi3Status fmi3Reset(fmi3Instance c) { return STATUS(instance_reset(c, "fmi3Reset")); }

/* ---- get and set ------------------------------------------------------------ */

/* ModelData holds Reals as double, Integers and Booleans as int; the API's arrays are
 * fmi3Float64, fmi3Int32 and fmi3Boolean (a C99 bool). Every value passes through a double on
 * its way, which is exact for 32-bit integers, so one getter and one setter serve all three
 * types with an element accessor each. */
typedef double (*ReadElement)(const void *values, size_t i);
typedef void (*WriteElement)(void *values, size_t i, double value);

static double read_float64(const void *values, size_t i) { return ((const fmi3Float64 *)values)[i]; }
static double read_int32(const void *values, size_t i) { return ((const fmi3Int32 *)values)[i]; }
static double read_boolean(const void *values, size_t i) { return ((const fmi3Boolean *)values)[i] ? 1.0 : 0.0; }
static void write_float64(void *values, size_t i, double x) { ((fmi3Float64 *)values)[i] = x; }
static void write_int32(void *values, size_t i, double x) { ((fmi3Int32 *)values)[i] = (fmi3Int32)x; }
static void write_boolean(void *values, size_t i, double x) { ((fmi3Boolean *)values)[i] = x != 0.0; }

static double load(ModelInstance *self, const VariableInfo *v)
{
    void *at = instance_value(self, v);
    return v->type == VAR_REAL ? *(double *)at : (double)*(int *)at;
}

static void store(ModelInstance *self, const VariableInfo *v, double x)
{
    void *at = instance_value(self, v);
    if (v->type == VAR_REAL)
        *(double *)at = x;
    else
        *(int *)at = v->type == VAR_BOOLEAN ? x != 0.0 : (int)x;
}

static fmi3Status get_values(fmi3Instance c, const char *function, VariableType type, const fmi3ValueReference vr[],
                             size_t nvr, void *values, size_t nValues, WriteElement put)
{
    ModelInstance *self = c;
    size_t i;
    if (!instance_begin_get(self, function, nvr, vr, values)) return fmi3Error;
    if (!counts_match(self, function, nvr, nValues)) return fmi3Error;
    for (i = 0; i < nvr; i++) {
        const VariableInfo *v;
        if (vr[i] == VR_TIME && type == VAR_REAL) {
            put(values, i, self->time);
            continue;
        }
        v = instance_variable(self, vr[i], type, function);
        if (!v) return fmi3Error;
        put(values, i, load(self, v));
    }
    return fmi3OK;
}

/* The variable a setter may write: not time, of `type`, settable now to `value`. */
static const VariableInfo *settable(ModelInstance *self, fmi3ValueReference vr, VariableType type, double value,
                                    const char *function)
{
    const VariableInfo *v;
    if (vr == VR_TIME) {
        model_error(self, "%s: time (value reference 0) is the independent variable and cannot be set", function);
        return NULL;
    }
    v = instance_variable(self, vr, type, function);
    return v && instance_settable(self, v, value) ? v : NULL;
}

/* Setters check every value before writing any, so a rejected call changes nothing. */
static fmi3Status set_values(fmi3Instance c, const char *function, VariableType type, const fmi3ValueReference vr[],
                             size_t nvr, const void *values, size_t nValues, ReadElement at)
{
    ModelInstance *self = c;
    size_t i;
    if (!instance_begin_set(self, function, nvr, vr, values)) return fmi3Error;
    if (!counts_match(self, function, nvr, nValues)) return fmi3Error;
    for (i = 0; i < nvr; i++)
        if (!settable(self, vr[i], type, at(values, i), function)) return fmi3Error;
    for (i = 0; i < nvr; i++)
        store(self, &MODEL_VARIABLE_TABLE[vr[i] - 1], at(values, i));
    instance_touched(self);
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues)
{
    return get_values(c, "fmi3GetFloat64", VAR_REAL, vr, nvr, values, nValues, write_float64);
}

fmi3Status fmi3GetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Int32 values[],
                        size_t nValues)
{
    return get_values(c, "fmi3GetInt32", VAR_INTEGER, vr, nvr, values, nValues, write_int32);
}

fmi3Status fmi3GetBoolean(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Boolean values[],
                          size_t nValues)
{
    return get_values(c, "fmi3GetBoolean", VAR_BOOLEAN, vr, nvr, values, nValues, write_boolean);
}

fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 values[],
                          size_t nValues)
{
    return set_values(c, "fmi3SetFloat64", VAR_REAL, vr, nvr, values, nValues, read_float64);
}

fmi3Status fmi3SetInt32(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 values[],
                        size_t nValues)
{
    return set_values(c, "fmi3SetInt32", VAR_INTEGER, vr, nvr, values, nValues, read_int32);
}

fmi3Status fmi3SetBoolean(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Boolean values[],
                          size_t nValues)
{
    return set_values(c, "fmi3SetBoolean", VAR_BOOLEAN, vr, nvr, values, nValues, read_boolean);
}

/* A get or set of a type this FMU has no variables of: fine for no values, an error naming the
 * variable's real type otherwise. */
static fmi3Status no_such_type(fmi3Instance c, const char *function, const fmi3ValueReference vr[], size_t nvr,
                               Operation op)
{
    ModelInstance *self = c;
    if (!instance_allowed(self, op, function)) return fmi3Error;
    if (nvr == 0) return fmi3OK;
    if (!vr) return refuse(c, function, "null value-reference array");
    if (vr[0] == VR_TIME) {
        model_error(self, "%s: time (value reference 0) is of type Float64", function);
    } else if (vr[0] >= 1 && vr[0] <= MODEL_N_VARIABLES) {
        const VariableInfo *v = &MODEL_VARIABLE_TABLE[vr[0] - 1];
        model_error(self, "%s: variable %s (value reference %u) is of type %s", function, v->name,
                    (unsigned)vr[0], TYPE_NAMES[v->type]);
    } else {
        model_error(self, "%s: unknown value reference %u", function, (unsigned)vr[0]);
    }
    return fmi3Error;
}

/* The numeric types this FMU does not use: each getter and setter pair only reports. */
#define NO_VARIABLES_OF_TYPE(T)                                                                          \
    fmi3Status fmi3Get##T(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3##T values[],  \
                          size_t nValues)                                                                \
    {                                                                                                    \
        (void)values;                                                                                    \
        (void)nValues;                                                                                   \
        return no_such_type(c, "fmi3Get" #T, vr, nvr, OP_GET);                                      \
    }                                                                                                    \
    fmi3Status fmi3Set##T(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,                    \
                          const fmi3##T values[], size_t nValues)                                        \
    {                                                                                                    \
        (void)values;                                                                                    \
        (void)nValues;                                                                                   \
        return no_such_type(c, "fmi3Set" #T, vr, nvr, OP_SET);                                      \
    }

NO_VARIABLES_OF_TYPE(Float32)
NO_VARIABLES_OF_TYPE(Int8)
NO_VARIABLES_OF_TYPE(UInt8)
NO_VARIABLES_OF_TYPE(Int16)
NO_VARIABLES_OF_TYPE(UInt16)
NO_VARIABLES_OF_TYPE(UInt32)
NO_VARIABLES_OF_TYPE(Int64)
NO_VARIABLES_OF_TYPE(UInt64)
NO_VARIABLES_OF_TYPE(String)

fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues)
{
    (void)valueSizes; (void)values; (void)nValues;
    return no_such_type(c, "fmi3GetBinary", vr, nvr, OP_GET);
}

fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues)
{
    (void)valueSizes; (void)values; (void)nValues;
    return no_such_type(c, "fmi3SetBinary", vr, nvr, OP_SET);
}

fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[])
{
    (void)values;
    return no_such_type(c, "fmi3GetClock", vr, nvr, OP_GET);
}

fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[])
{
    (void)values;
    return no_such_type(c, "fmi3SetClock", vr, nvr, OP_SET);
}

/* ---- stepping ----------------------------------------------------------------- */

fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    ModelInstance *self = c;
    int ok;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!self) return fmi3Error;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime)
        return refuse(c, "fmi3DoStep", "null output argument");
    ok = instance_do_step(self, "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = self->time;
    return STATUS(ok);
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                    const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues)
{
    (void)vr; (void)nvr; (void)orders; (void)values; (void)nValues;
    return refuse(c, "fmi3GetOutputDerivatives", "output derivatives are not provided");
}

/* ---- FMU state ------------------------------------------------------------------ */

fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *FMUState)
{
    return STATUS(instance_get_state(c, "fmi3GetFMUState", FMUState));
}

fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState FMUState)
{
    return STATUS(instance_set_state(c, "fmi3SetFMUState", FMUState));
}

fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *FMUState)
{
    (void)c;
    instance_free_state(FMUState);
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState FMUState, size_t *size)
{
    (void)c;
    (void)FMUState;
    if (!size) return fmi3Error;
    *size = instance_state_size();
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size)
{
    return STATUS(instance_serialize_state(c, "fmi3SerializeFMUState", FMUState, serializedState, size));
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    return STATUS(instance_deserialize_state(c, "fmi3DeserializeFMUState", serializedState, size, FMUState));
}

/* ---- functions of features this FMU does not provide ---------------------------- */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    (void)valueReference; (void)nDependencies;
    return refuse(c, "fmi3GetNumberOfVariableDependencies", "dependencies are in the model description only");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies)
{
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds; (void)nDependencies;
    return refuse(c, "fmi3GetVariableDependencies", "dependencies are in the model description only");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance c, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity;
    (void)nSensitivity;
    return refuse(c, "fmi3GetDirectionalDerivative", "not provided");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance c, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity;
    (void)nSensitivity;
    return refuse(c, "fmi3GetAdjointDerivative", "not provided");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance c)
{
    return refuse(c, "fmi3EnterConfigurationMode", "this FMU has no structural parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance c)
{
    return refuse(c, "fmi3ExitConfigurationMode", "this FMU has no structural parameters");
}

#define NO_CLOCKS "this FMU has no clocks"

fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[])
{
    (void)vr; (void)nvr; (void)intervals; (void)qualifiers;
    return refuse(c, "fmi3GetIntervalDecimal", NO_CLOCKS);
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[])
{
    (void)vr; (void)nvr; (void)counters; (void)resolutions; (void)qualifiers;
    return refuse(c, "fmi3GetIntervalFraction", NO_CLOCKS);
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 shifts[])
{
    (void)vr; (void)nvr; (void)shifts;
    return refuse(c, "fmi3GetShiftDecimal", NO_CLOCKS);
}

fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[])
{
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    return refuse(c, "fmi3GetShiftFraction", NO_CLOCKS);
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                  const fmi3Float64 intervals[])
{
    (void)vr; (void)nvr; (void)intervals;
    return refuse(c, "fmi3SetIntervalDecimal", NO_CLOCKS);
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    return refuse(c, "fmi3SetIntervalFraction", NO_CLOCKS);
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 shifts[])
{
    (void)vr; (void)nvr; (void)shifts;
    return refuse(c, "fmi3SetShiftDecimal", NO_CLOCKS);
}

fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    (void)vr; (void)nvr; (void)counters; (void)resolutions;
    return refuse(c, "fmi3SetShiftFraction", NO_CLOCKS);
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clockReference, fmi3Float64 activationTime)
{
    (void)clockReference; (void)activationTime;
    return refuse(c, "fmi3ActivateModelPartition", NO_CLOCKS);
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c)
{
    return refuse(c, "fmi3EvaluateDiscreteStates", "this FMU has no event mode");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime)
{
    (void)discreteStatesNeedUpdate; (void)terminateSimulation; (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged; (void)nextEventTimeDefined; (void)nextEventTime;
    return refuse(c, "fmi3UpdateDiscreteStates", "this FMU has no event mode");
}

#define CS_ONLY "this FMU supports co-simulation only"

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { return refuse(c, "fmi3EnterContinuousTimeMode", CS_ONLY); }

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    return refuse(c, "fmi3CompletedIntegratorStep", CS_ONLY);
}

fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 time)
{
    (void)time;
    return refuse(c, "fmi3SetTime", CS_ONLY);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    return refuse(c, "fmi3SetContinuousStates", CS_ONLY);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 derivatives[], size_t nContinuousStates)
{
    (void)derivatives; (void)nContinuousStates;
    return refuse(c, "fmi3GetContinuousStateDerivatives", CS_ONLY);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 eventIndicators[], size_t nEventIndicators)
{
    (void)eventIndicators; (void)nEventIndicators;
    return refuse(c, "fmi3GetEventIndicators", CS_ONLY);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    return refuse(c, "fmi3GetContinuousStates", CS_ONLY);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 nominals[], size_t nContinuousStates)
{
    (void)nominals; (void)nContinuousStates;
    return refuse(c, "fmi3GetNominalsOfContinuousStates", CS_ONLY);
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *nEventIndicators)
{
    (void)nEventIndicators;
    return refuse(c, "fmi3GetNumberOfEventIndicators", CS_ONLY);
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *nContinuousStates)
{
    (void)nContinuousStates;
    return refuse(c, "fmi3GetNumberOfContinuousStates", CS_ONLY);
}
