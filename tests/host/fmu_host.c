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

#if FMI_VERSION == 2
static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    va_list args;
    (void)env;
    fprintf(stderr, "[%s] %s (status %d): ", category, instance, (int)status);
    va_start(args, message);   /* FMI 2.0: the message is a printf format */
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}
#else
static void log_message(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env;
    fprintf(stderr, "[%s] (status %d): %s\n", category, (int)status, message);   /* plain text in FMI 3.0 */
}
#endif

int main(int argc, char **argv)
{
    char path[4096];
    const char *unzipdir, *model, *token;
    double h, t;
    long n_steps, k;
    int i, n_out = 0, n_set;
    ValueReference out_vr[MAX_VALUES];
    double out[MAX_VALUES];
    Setting settings[MAX_VALUES];
    char *list, *item;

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
    list = argv[argc - 1];
    for (item = strtok(list, ","); item && n_out < MAX_VALUES; item = strtok(NULL, ","))
        out_vr[n_out++] = (ValueReference)strtoul(item, NULL, 10);

    snprintf(path, sizeof path, "%s/binaries/" PLATFORM "/%s.so", unzipdir, model);
    library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!library) {
        fprintf(stderr, "fmu_host: cannot load %s: %s\n", path, dlerror());
        return 1;
    }

#if FMI_VERSION == 2
    {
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
        fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
        fmi2Component c;
        char resources[4200];

        load(&instantiate, "fmi2Instantiate");
        load(&setup, "fmi2SetupExperiment");
        load(&enter, "fmi2EnterInitializationMode");
        load(&exit_init, "fmi2ExitInitializationMode");
        load(&set_real, "fmi2SetReal");
        load(&set_integer, "fmi2SetInteger");
        load(&get_real, "fmi2GetReal");
        load(&do_step, "fmi2DoStep");
        load(&terminate, "fmi2Terminate");
        load(&free_instance, "fmi2FreeInstance");

        snprintf(resources, sizeof resources, "file://%s/resources", unzipdir);
        c = instantiate("host", fmi2CoSimulation, token, resources, &callbacks, fmi2False, fmi2False);
        if (!c) fail("fmi2Instantiate");
        if (setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) > fmi2Warning) fail("fmi2SetupExperiment");
        for (i = 0; i < n_set; i++) {
            Integer x = (Integer)settings[i].value;
            if (settings[i].kind == 'r' ? set_real(c, &settings[i].vr, 1, &settings[i].value) > fmi2Warning
                                        : set_integer(c, &settings[i].vr, 1, &x) > fmi2Warning)
                fail(settings[i].kind == 'r' ? "fmi2SetReal" : "fmi2SetInteger");
        }
        if (enter(c) > fmi2Warning) fail("fmi2EnterInitializationMode");
        if (exit_init(c) > fmi2Warning) fail("fmi2ExitInitializationMode");
        for (k = 0; k <= n_steps; k++) {
            t = (double)k * h;   /* count ticks: no float drift in the communication points */
            if (get_real(c, out_vr, (size_t)n_out, out) > fmi2Warning) fail("fmi2GetReal");
            print_row(t, out, n_out);
            if (k < n_steps && do_step(c, t, h, fmi2True) > fmi2Warning) fail("fmi2DoStep");
        }
        if (terminate(c) > fmi2Warning) fail("fmi2Terminate");
        free_instance(c);
    }
#else
    {
        fmi3InstantiateCoSimulationTYPE *instantiate;
        fmi3EnterInitializationModeTYPE *enter;
        fmi3ExitInitializationModeTYPE *exit_init;
        fmi3SetFloat64TYPE *set_float64;
        fmi3SetInt32TYPE *set_int32;
        fmi3GetFloat64TYPE *get_float64;
        fmi3DoStepTYPE *do_step;
        fmi3TerminateTYPE *terminate;
        fmi3FreeInstanceTYPE *free_instance;
        fmi3Instance c;
        char resources[4200];

        load(&instantiate, "fmi3InstantiateCoSimulation");
        load(&enter, "fmi3EnterInitializationMode");
        load(&exit_init, "fmi3ExitInitializationMode");
        load(&set_float64, "fmi3SetFloat64");
        load(&set_int32, "fmi3SetInt32");
        load(&get_float64, "fmi3GetFloat64");
        load(&do_step, "fmi3DoStep");
        load(&terminate, "fmi3Terminate");
        load(&free_instance, "fmi3FreeInstance");

        snprintf(resources, sizeof resources, "%s/resources/", unzipdir);
        c = instantiate("host", token, resources, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL,
                        log_message, NULL);
        if (!c) fail("fmi3InstantiateCoSimulation");
        for (i = 0; i < n_set; i++) {
            Integer x = (Integer)settings[i].value;
            if (settings[i].kind == 'r' ? set_float64(c, &settings[i].vr, 1, &settings[i].value, 1) > fmi3Warning
                                        : set_int32(c, &settings[i].vr, 1, &x, 1) > fmi3Warning)
                fail(settings[i].kind == 'r' ? "fmi3SetFloat64" : "fmi3SetInt32");
        }
        if (enter(c, fmi3False, 0.0, 0.0, fmi3False, 0.0) > fmi3Warning) fail("fmi3EnterInitializationMode");
        if (exit_init(c) > fmi3Warning) fail("fmi3ExitInitializationMode");
        for (k = 0; k <= n_steps; k++) {
            fmi3Boolean event, stop, early;
            fmi3Float64 reached;
            t = (double)k * h;   /* count ticks: no float drift in the communication points */
            if (get_float64(c, out_vr, (size_t)n_out, out, (size_t)n_out) > fmi3Warning) fail("fmi3GetFloat64");
            print_row(t, out, n_out);
            if (k < n_steps && do_step(c, t, h, fmi3True, &event, &stop, &early, &reached) > fmi3Warning)
                fail("fmi3DoStep");
        }
        if (terminate(c) > fmi3Warning) fail("fmi3Terminate");
        free_instance(c);
    }
#endif
    dlclose(library);
    return 0;
}
