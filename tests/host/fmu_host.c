/* A minimal non-Python FMI co-simulation importer, for tests/test_c_host.py.
 *
 * It loads <unzipdir>/binaries/<platform>/<model>.so with dlopen, instantiates
 * it with its own callbacks (logger to stderr), sets parameters and input start
 * values, initializes, steps with a fixed communication step and prints the
 * requested Real (FMI 3: Float64) values at every communication point, one line
 * "t v1 v2 ..." with 17 significant digits. Compile with -DFMI_VERSION=2 or 3
 * against the FMI headers the FMU build uses.
 *
 * usage: fmu_host UNZIPDIR MODEL TOKEN STEP N_STEPS [r:VR=VALUE | i:VR=VALUE ...] VR[,VR...]
 *   r: sets a Real/Float64, i: an Integer/Int32, before initialization; the last
 *   argument lists the value references to print. Exit 0 on success, 1 when an
 *   FMI call fails (the FMU's messages are on stderr), 2 on bad arguments. */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifndef FMI_VERSION
#error "compile with -DFMI_VERSION=2 or -DFMI_VERSION=3"
#endif

#if FMI_VERSION == 2
#include "fmi2Functions.h"
#define PLATFORM "linux64"
typedef fmi2ValueReference ValueReference;
typedef fmi2Integer Integer;
#else
#include "fmi3Functions.h"
#define PLATFORM "x86_64-linux"
typedef fmi3ValueReference ValueReference;
typedef fmi3Int32 Integer;
#endif

#define MAX_VALUES 64

static void *library;

/* dlsym returns an object pointer; POSIX guarantees it converts to a function pointer. */
static void load(void *function_pointer, const char *name)
{
    void *symbol = dlsym(library, name);
    if (!symbol) {
        fprintf(stderr, "fmu_host: symbol %s not found: %s\n", name, dlerror());
        exit(1);
    }
    memcpy(function_pointer, &symbol, sizeof symbol);
}

static void fail(const char *call)
{
    fprintf(stderr, "fmu_host: %s failed\n", call);
    exit(1);
}

/* One "r:VR=VALUE" or "i:VR=VALUE" argument. */
typedef struct {
    char kind;
    ValueReference vr;
    double value;
} Setting;

static int parse_settings(int first, int last, char **argv, Setting *settings)
{
    int i, n = 0;
    for (i = first; i < last && n < MAX_VALUES; i++, n++) {
        const char *eq = strchr(argv[i], '=');
        if (!eq || (argv[i][0] != 'r' && argv[i][0] != 'i') || argv[i][1] != ':') {
            fprintf(stderr, "fmu_host: bad setting %s\n", argv[i]);
            exit(2);
        }
        settings[n].kind = argv[i][0];
        settings[n].vr = (ValueReference)strtoul(argv[i] + 2, NULL, 10);
        settings[n].value = strtod(eq + 1, NULL);
    }
    return n;
}

static void print_row(double t, const double *values, int n)
{
    int i;
    printf("%.17g", t);
    for (i = 0; i < n; i++) printf(" %.17g", values[i]);
    printf("\n");
}

/* ---- the version-specific part: load, instantiate, set, initialize, get, step, finish.
 * Each function returns 1 on success; on failure the FMU's reason is already on stderr. */
#if FMI_VERSION == 2
static struct {
    fmi2InstantiateTYPE *instantiate;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2SetRealTYPE *set_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2GetRealTYPE *get_real;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *free_instance;
} api;
static fmi2Component instance;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    va_list args;
    (void)env;
    fprintf(stderr, "[%s] %s (status %d): ", category, name, (int)status);
    va_start(args, message);   /* FMI 2.0: the message is a printf format */
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}

static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

static void load_api(void)
{
    load(&api.instantiate, "fmi2Instantiate");
    load(&api.setup, "fmi2SetupExperiment");
    load(&api.enter, "fmi2EnterInitializationMode");
    load(&api.exit_init, "fmi2ExitInitializationMode");
    load(&api.set_real, "fmi2SetReal");
    load(&api.set_integer, "fmi2SetInteger");
    load(&api.get_real, "fmi2GetReal");
    load(&api.do_step, "fmi2DoStep");
    load(&api.terminate, "fmi2Terminate");
    load(&api.free_instance, "fmi2FreeInstance");
}

static int instantiate(const char *unzipdir, const char *token)
{
    char resources[4200];
    snprintf(resources, sizeof resources, "file://%s/resources", unzipdir);
    instance = api.instantiate("host", fmi2CoSimulation, token, resources, &callbacks, fmi2False, fmi2False);
    return instance && api.setup(instance, fmi2False, 0.0, 0.0, fmi2False, 0.0) <= fmi2Warning;
}

static int set_value(const Setting *s)
{
    Integer x = (Integer)s->value;
    return (s->kind == 'r' ? api.set_real(instance, &s->vr, 1, &s->value) : api.set_integer(instance, &s->vr, 1, &x))
           <= fmi2Warning;
}

static int initialize(void)
{
    return api.enter(instance) <= fmi2Warning && api.exit_init(instance) <= fmi2Warning;
}

static int get_reals(const ValueReference *vr, int n, double *out)
{
    return api.get_real(instance, vr, (size_t)n, out) <= fmi2Warning;
}

static int step(double t, double h) { return api.do_step(instance, t, h, fmi2True) <= fmi2Warning; }

static int finish(void)
{
    int ok = api.terminate(instance) <= fmi2Warning;
    api.free_instance(instance);
    return ok;
}
#else
static struct {
    fmi3InstantiateCoSimulationTYPE *instantiate;
    fmi3EnterInitializationModeTYPE *enter;
    fmi3ExitInitializationModeTYPE *exit_init;
    fmi3SetFloat64TYPE *set_float64;
    fmi3SetInt32TYPE *set_int32;
    fmi3GetFloat64TYPE *get_float64;
    fmi3DoStepTYPE *do_step;
    fmi3TerminateTYPE *terminate;
    fmi3FreeInstanceTYPE *free_instance;
} api;
static fmi3Instance instance;

static void log_message(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env;
    fprintf(stderr, "[%s] (status %d): %s\n", category, (int)status, message);   /* plain text in FMI 3.0 */
}

static void load_api(void)
{
    load(&api.instantiate, "fmi3InstantiateCoSimulation");
    load(&api.enter, "fmi3EnterInitializationMode");
    load(&api.exit_init, "fmi3ExitInitializationMode");
    load(&api.set_float64, "fmi3SetFloat64");
    load(&api.set_int32, "fmi3SetInt32");
    load(&api.get_float64, "fmi3GetFloat64");
    load(&api.do_step, "fmi3DoStep");
    load(&api.terminate, "fmi3Terminate");
    load(&api.free_instance, "fmi3FreeInstance");
}

static int instantiate(const char *unzipdir, const char *token)
{
    char resources[4200];
    snprintf(resources, sizeof resources, "%s/resources/", unzipdir);
    instance = api.instantiate("host", token, resources, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL,
                               log_message, NULL);
    return instance != NULL;
}

static int set_value(const Setting *s)
{
    Integer x = (Integer)s->value;
    return (s->kind == 'r' ? api.set_float64(instance, &s->vr, 1, &s->value, 1)
                           : api.set_int32(instance, &s->vr, 1, &x, 1)) <= fmi3Warning;
}

static int initialize(void)
{
    return api.enter(instance, fmi3False, 0.0, 0.0, fmi3False, 0.0) <= fmi3Warning &&
           api.exit_init(instance) <= fmi3Warning;
}

static int get_reals(const ValueReference *vr, int n, double *out)
{
    return api.get_float64(instance, vr, (size_t)n, out, (size_t)n) <= fmi3Warning;
}

static int step(double t, double h)
{
    fmi3Boolean event, stop, early;
    fmi3Float64 reached;
    return api.do_step(instance, t, h, fmi3True, &event, &stop, &early, &reached) <= fmi3Warning;
}

static int finish(void)
{
    int ok = api.terminate(instance) <= fmi3Warning;
    api.free_instance(instance);
    return ok;
}
#endif

/* ---- the importer ---------------------------------------------------------------------- */

int main(int argc, char **argv)
{
    char path[4096];
    const char *unzipdir, *model, *token;
    double h;
    long n_steps, k;
    int i, n_out = 0, n_set;
    ValueReference out_vr[MAX_VALUES];
    double out[MAX_VALUES];
    Setting settings[MAX_VALUES];
    char *item;

    if (argc < 7) {
        fprintf(stderr, "usage: %s UNZIPDIR MODEL TOKEN STEP N_STEPS [r:VR=VALUE|i:VR=VALUE ...] VR[,VR...]\n",
                argv[0]);
        return 2;
    }
    unzipdir = argv[1];
    model = argv[2];
    token = argv[3];
    h = strtod(argv[4], NULL);
    n_steps = strtol(argv[5], NULL, 10);
    n_set = parse_settings(6, argc - 1, argv, settings);
    for (item = strtok(argv[argc - 1], ","); item && n_out < MAX_VALUES; item = strtok(NULL, ","))
        out_vr[n_out++] = (ValueReference)strtoul(item, NULL, 10);

    snprintf(path, sizeof path, "%s/binaries/" PLATFORM "/%s.so", unzipdir, model);
    library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!library) {
        fprintf(stderr, "fmu_host: cannot load %s: %s\n", path, dlerror());
        return 1;
    }
    load_api();
    if (!instantiate(unzipdir, token)) fail("instantiate");
    for (i = 0; i < n_set; i++)   /* parameters and input start values, before initialization */
        if (!set_value(&settings[i])) fail(settings[i].kind == 'r' ? "set Real/Float64" : "set Integer/Int32");
    if (!initialize()) fail("initialize");
    for (k = 0; k <= n_steps; k++) {
        double t = (double)k * h;   /* count ticks: no float drift in the communication points */
        if (!get_reals(out_vr, n_out, out)) fail("get Real/Float64");
        print_row(t, out, n_out);
        if (k < n_steps && !step(t, h)) fail("doStep");
    }
    if (!finish()) fail("terminate");
    dlclose(library);
    return 0;
}
