/* FMU-level fuzzer: random FMI call sequences against one component, built with its sources.
 *
 * Built by tests/fuzz/build.py with -fsanitize=address,undefined -fno-sanitize-recover=all,
 * statically linked with the component's model.c, its generated variables.c and the shared FMI
 * layer (fmi_instance.c, solver.c and fmi2_wrapper.c or fmi3_wrapper.c, FUZZ_FMI = 2 or 3), so
 * every call goes through the real FMI functions of the binary an importer loads.
 *
 * Each case is one child process (fork): a fresh instance, then up to 60 calls drawn at random:
 * the life cycle in any order (wrong order included), get and set of any value reference (also
 * unknown ones and the wrong type) with special values (NaN, inf, huge, negative, the bounds and
 * one past them), steps with odd h and wrong communication points, reset, debug logging, and
 * FMU states: get/set/free, serialize/deserialize round trips (which must succeed), and forged
 * states: truncated or extended, bit-flipped, garbage, a variable or any aligned word of the body
 * overwritten with a special value (with the checksum forged too, so the range checks behind it
 * are reached), another component's state (--foreign), with this FMU's magic pasted on.
 * A finding is a child that does not exit 0: a sanitizer report (the child aborts), a crash, a
 * valid state refused, or a case running past --timeout seconds (SIGALRM).
 *
 *   fmu_fuzz --cases N [--seed S] [--timeout SEC] [--foreign FILE]...   run N cases, seeds S..S+N-1
 *   fmu_fuzz --case I [--seed S] [--foreign FILE]... [--verbose]         replay case I in-process
 *   fmu_fuzz --dump-state FILE                                           write a valid serialized state
 * Prints one line "fuzz <Model> FMI <v>: seed S, N cases, F findings, T s"; exit 0 when F = 0. */
#define _POSIX_C_SOURCE 200809L
#include <float.h>
#include <limits.h>
#include <math.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "fmi_model.h"

#define STR2(x) #x
#define STR(x) STR2(x)
#define MODEL_NAME STR(MODEL_IDENTIFIER)

/* ---- random numbers (splitmix64) ------------------------------------------------ */

static unsigned long long rng_state;

static unsigned long long next_u64(void)
{
    unsigned long long z = (rng_state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static unsigned pick(unsigned n) { return n ? (unsigned)(next_u64() % n) : 0; }
static int chance(unsigned percent) { return pick(100) < percent; }
static double uniform(double lo, double hi) { return lo + (hi - lo) * ((double)(next_u64() >> 11) / 9007199254740992.0); }

/* ---- the FMI version in use ------------------------------------------------------- */

static unsigned long n_messages;
static char last_message[2048];
static int verbose;   /* --verbose: every FMU message to stderr (with --case) */

#if FUZZ_FMI == 2
#include "fmi2Functions.h"
typedef fmi2Component Comp;
typedef fmi2FMUstate FState;
#define FMI_OK fmi2OK

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    va_list args;
    (void)env; (void)name; (void)status; (void)category;
    va_start(args, message);
    vsnprintf(last_message, sizeof last_message, message, args);   /* the FMU escapes '%' */
    va_end(args);
    n_messages++;
    if (verbose) fprintf(stderr, "[fmu] %s\n", last_message);
}

static const fmi2CallbackFunctions CALLBACKS = {logger, calloc, free, NULL, NULL};

static Comp api_instantiate(const char *token, int logging) {
    return fmi2Instantiate("fuzz", fmi2CoSimulation, token, "file:///tmp", &CALLBACKS, fmi2False, logging);
}
static void api_free(Comp c) { fmi2FreeInstance(c); }
static int api_setup(Comp c, double start, int stop_defined, double stop) {
    return fmi2SetupExperiment(c, fmi2False, 0.0, start, stop_defined, stop);
}
static int api_enter(Comp c, double start) { (void)start; return fmi2EnterInitializationMode(c); }
static int api_exit(Comp c) { return fmi2ExitInitializationMode(c); }
static int api_terminate(Comp c) { return fmi2Terminate(c); }
static int api_reset(Comp c) { return fmi2Reset(c); }
static int api_logging(Comp c, int on, size_t n, const char *const cats[]) { return fmi2SetDebugLogging(c, on, n, cats); }
static int api_set_real(Comp c, const unsigned *vr, size_t n, const double *x) { return fmi2SetReal(c, vr, n, x); }
static int api_get_real(Comp c, const unsigned *vr, size_t n, double *x) { return fmi2GetReal(c, vr, n, x); }
static int api_set_int(Comp c, const unsigned *vr, size_t n, const int *x) { return fmi2SetInteger(c, vr, n, x); }
static int api_get_int(Comp c, const unsigned *vr, size_t n, int *x) { return fmi2GetInteger(c, vr, n, x); }
static int api_set_bool(Comp c, const unsigned *vr, size_t n, const int *x) { return fmi2SetBoolean(c, vr, n, x); }
static int api_get_bool(Comp c, const unsigned *vr, size_t n, int *x) { return fmi2GetBoolean(c, vr, n, x); }
static int api_step(Comp c, double t, double h) { return fmi2DoStep(c, t, h, fmi2True); }
static int api_get_state(Comp c, FState *s) { return fmi2GetFMUstate(c, s); }
static int api_set_state(Comp c, FState s) { return fmi2SetFMUstate(c, s); }
static int api_free_state(Comp c, FState *s) { return fmi2FreeFMUstate(c, s); }
static int api_state_size(Comp c, FState s, size_t *n) { return fmi2SerializedFMUstateSize(c, s, n); }
static int api_serialize(Comp c, FState s, unsigned char *b, size_t n) { return fmi2SerializeFMUstate(c, s, (fmi2Byte *)b, n); }
static int api_deserialize(Comp c, const unsigned char *b, size_t n, FState *s) {
    return fmi2DeSerializeFMUstate(c, (const fmi2Byte *)b, n, s);
}
#else
#include "fmi3Functions.h"
typedef fmi3Instance Comp;
typedef fmi3FMUState FState;
#define FMI_OK fmi3OK

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env; (void)status; (void)category;
    snprintf(last_message, sizeof last_message, "%s", message);
    n_messages++;
    if (verbose) fprintf(stderr, "[fmu] %s\n", last_message);
}

static Comp api_instantiate(const char *token, int logging) {
    return fmi3InstantiateCoSimulation("fuzz", token, "/tmp", fmi3False, logging != 0, fmi3False, fmi3False, NULL, 0,
                                       NULL, logger, NULL);
}
static void api_free(Comp c) { fmi3FreeInstance(c); }
static double start_time;
static int api_setup(Comp c, double start, int stop_defined, double stop) {
    (void)c; (void)stop_defined; (void)stop;
    start_time = start;
    return fmi3OK;
}
static int api_enter(Comp c, double start) {
    return fmi3EnterInitializationMode(c, fmi3False, 0.0, chance(50) ? start_time : start, chance(10), start + 1.0);
}
static int api_exit(Comp c) { return fmi3ExitInitializationMode(c); }
static int api_terminate(Comp c) { return fmi3Terminate(c); }
static int api_reset(Comp c) { return fmi3Reset(c); }
static int api_logging(Comp c, int on, size_t n, const char *const cats[]) { return fmi3SetDebugLogging(c, on != 0, n, cats); }
static int api_set_real(Comp c, const unsigned *vr, size_t n, const double *x) { return fmi3SetFloat64(c, vr, n, x, n); }
static int api_get_real(Comp c, const unsigned *vr, size_t n, double *x) { return fmi3GetFloat64(c, vr, n, x, n); }
static int api_set_int(Comp c, const unsigned *vr, size_t n, const int *x) { return fmi3SetInt32(c, vr, n, x, n); }
static int api_get_int(Comp c, const unsigned *vr, size_t n, int *x) { return fmi3GetInt32(c, vr, n, x, n); }
static int api_set_bool(Comp c, const unsigned *vr, size_t n, const int *x) {
    fmi3Boolean b[16];
    size_t i;
    for (i = 0; i < n && i < 16; i++) b[i] = x[i] != 0;
    return fmi3SetBoolean(c, vr, n, x ? b : NULL, n);
}
static int api_get_bool(Comp c, const unsigned *vr, size_t n, int *x) {
    fmi3Boolean b[16];
    size_t i;
    int status = fmi3GetBoolean(c, vr, n, x ? b : NULL, n);
    if (status == fmi3OK && x) for (i = 0; i < n && i < 16; i++) x[i] = b[i];
    return status;
}
static int api_step(Comp c, double t, double h) {
    fmi3Boolean event = fmi3False, stop = fmi3False, early = fmi3False;
    fmi3Float64 last = 0.0;
    return fmi3DoStep(c, t, h, fmi3True, &event, &stop, &early, &last);
}
static int api_get_state(Comp c, FState *s) { return fmi3GetFMUState(c, s); }
static int api_set_state(Comp c, FState s) { return fmi3SetFMUState(c, s); }
static int api_free_state(Comp c, FState *s) { return fmi3FreeFMUState(c, s); }
static int api_state_size(Comp c, FState s, size_t *n) { return fmi3SerializedFMUStateSize(c, s, n); }
static int api_serialize(Comp c, FState s, unsigned char *b, size_t n) { return fmi3SerializeFMUState(c, s, b, n); }
static int api_deserialize(Comp c, const unsigned char *b, size_t n, FState *s) { return fmi3DeserializeFMUState(c, b, n, s); }
#endif

/* ---- what the fuzzer knows of the FMU -------------------------------------------------- */

/* Where ModelData starts inside a serialized state, found by a marker value (see probe), so the
 * fuzzer can forge single variables without depending on the state's header layout. */
static size_t model_offset, state_size;
static unsigned char *foreign[8];
static size_t foreign_size[8];
static int n_foreign;

/* The documented header of a serialized state (docs/fmus.md): bytes 0-3 magic, 4-7 CRC-32 of the
 * bytes from 16 on. A forger who knows it can make a checksum fit; the FMU must still refuse. */
#define STATE_HEADER 16

static unsigned crc32_of(const unsigned char *p, size_t n)
{
    unsigned crc = 0xFFFFFFFFu;
    size_t i;
    int k;
    for (i = 0; i < n; i++) {
        crc ^= p[i];
        for (k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

static void reseal(unsigned char *bytes, size_t n)
{
    unsigned crc;
    if (n < STATE_HEADER) return;
    crc = crc32_of(bytes + STATE_HEADER, n - STATE_HEADER);
    memcpy(bytes + 4, &crc, 4);
}

static double special_real(const VariableInfo *v)
{
    static const double values[] = {0.0, -0.0, 1.0, -1.0, 2.0, 0.5, 1e-3, -1e-3, 1e6, -1e6, 1e300, -1e300,
                                    DBL_MAX, -DBL_MAX, DBL_MIN, 5e-324, 1e-300, 3.0e9, -3.0e9};
    const unsigned k = pick(30);
    if (k < sizeof values / sizeof values[0]) return values[k];
    switch (k) {
    case 20: return NAN;
    case 21: return INFINITY;
    case 22: return -INFINITY;
    case 23: return v && v->low_kind != BOUND_NONE ? v->low : 0.0;
    case 24: return v && v->high_kind != BOUND_NONE ? v->high : 1.0;
    case 25: return v && v->high_kind != BOUND_NONE ? nextafter(v->high, INFINITY) : 1e9;
    case 26: return v && v->low_kind != BOUND_NONE ? nextafter(v->low, -INFINITY) : -1e9;
    default: return uniform(-10.0, 10.0);
    }
}

static int special_int(const VariableInfo *v)
{
    static const int values[] = {0, 1, -1, 2, 5, 100, 101, 1000, 8192, 8193, 100000, 100001, 1000000,
                                 INT_MAX, INT_MIN, INT_MAX - 1, INT_MIN + 1, 65536, -65536};
    const unsigned k = pick(26);
    if (k < sizeof values / sizeof values[0]) return values[k];
    switch (k) {
    case 20: return v && v->low_kind != BOUND_NONE ? (int)v->low : 0;
    case 21: return v && v->high_kind != BOUND_NONE ? (int)v->high : 1;
    case 22: return v && v->high_kind != BOUND_NONE && v->high < INT_MAX ? (int)v->high + 1 : 3;
    case 23: return v && v->low_kind != BOUND_NONE && v->low > INT_MIN ? (int)v->low - 1 : -2;
    default: return (int)pick(64);
    }
}

/* A value reference: usually a real one, sometimes time (0 in FMI 3), unknown or huge. */
static unsigned pick_vr(void)
{
    const unsigned k = pick(20);
    if (k == 0) return 0;
    if (k == 1) return (unsigned)MODEL_N_VARIABLES + 1 + pick(3);
    if (k == 2) return 0xFFFFFFFFu - pick(2);
    return 1 + pick((unsigned)MODEL_N_VARIABLES);
}

static const VariableInfo *info(unsigned vr)
{
    return vr >= 1 && vr <= MODEL_N_VARIABLES ? &MODEL_VARIABLE_TABLE[vr - 1] : NULL;
}

/* A random variable of `type` (NULL if the FMU has none). */
static const VariableInfo *pick_of_type(VariableType type)
{
    size_t i, n = 0, want;
    for (i = 0; i < MODEL_N_VARIABLES; i++) n += MODEL_VARIABLE_TABLE[i].type == type;
    if (!n) return NULL;
    want = pick((unsigned)n);
    for (i = 0; i < MODEL_N_VARIABLES; i++)
        if (MODEL_VARIABLE_TABLE[i].type == type && want-- == 0) return &MODEL_VARIABLE_TABLE[i];
    return NULL;
}

/* ---- forged states ------------------------------------------------------------------ */

static void fail(const char *what)
{
    fprintf(stderr, "FINDING: %s (last FMU message: %s)\n", what, last_message);
    abort();
}

/* Overwrite one variable of a serialized state with a special value. */
static void forge_variable(unsigned char *bytes, size_t n)
{
    const VariableInfo *v = &MODEL_VARIABLE_TABLE[pick((unsigned)MODEL_N_VARIABLES)];
    const size_t at = model_offset + v->offset;
    if (v->type == VAR_REAL) {
        double x = special_real(v);
        if (at + sizeof x <= n) memcpy(bytes + at, &x, sizeof x);
    } else {
        int x = v->type == VAR_BOOLEAN && chance(50) ? (int)pick(4) - 1 : special_int(v);
        if (at + sizeof x <= n) memcpy(bytes + at, &x, sizeof x);
    }
}

/* Overwrite an aligned word anywhere after the header (the state machine's fields, internal model state). */
static void forge_word(unsigned char *bytes, size_t n)
{
    size_t at;
    if (n < STATE_HEADER + 8) return;
    at = STATE_HEADER + 4 * pick((unsigned)((n - STATE_HEADER - 8) / 4));
    if (chance(50)) {
        int x = special_int(NULL);
        memcpy(bytes + at, &x, sizeof x);
    } else if (chance(50)) {
        long long x = chance(50) ? LLONG_MAX - (long long)pick(3) : -(long long)pick(5) - 1;
        memcpy(bytes + (at & ~(size_t)7), &x, sizeof x);
    } else {
        double x = special_real(NULL);
        memcpy(bytes + (at & ~(size_t)7), &x, sizeof x);
    }
}

/* A forged serialized state of size *n built from a valid one (`valid`, state_size bytes). */
static unsigned char *forge(const unsigned char *valid, size_t *n)
{
    unsigned char *b;
    size_t size = state_size, i;
    const unsigned kind = pick(8);
    if (kind == 0) size = chance(50) ? pick((unsigned)state_size) : state_size + 1 + pick(64);
    if (kind == 6 && n_foreign) {
        const int f = (int)pick((unsigned)n_foreign);
        size = chance(70) ? foreign_size[f] : state_size;
        b = calloc(size + 1, 1);
        if (!b) abort();
        memcpy(b, foreign[f], size < foreign_size[f] ? size : foreign_size[f]);
        if (chance(50) && size >= 4) memcpy(b, valid, 4);    /* this FMU's magic on another's state */
        if (chance(60)) reseal(b, size);
        *n = size;
        return b;
    }
    b = calloc(size + 1, 1);
    if (!b) abort();
    memcpy(b, valid, size < state_size ? size : state_size);
    switch (kind) {
    case 1:   /* bit flips, checksum left as is */
        for (i = 1 + pick(8); i > 0; i--) b[pick((unsigned)size)] ^= (unsigned char)(1u << pick(8));
        break;
    case 2:   /* garbage */
        for (i = chance(50) ? 0 : STATE_HEADER; i < size; i++) b[i] = (unsigned char)next_u64();
        if (chance(50)) reseal(b, size);
        break;
    case 3: case 4:   /* one or a few variables out of range, checksum forged */
        for (i = 1 + pick(3); i > 0; i--) forge_variable(b, size);
        if (chance(90)) reseal(b, size);
        break;
    case 5: case 7:   /* any word of the body, checksum forged */
        for (i = 1 + pick(3); i > 0; i--) forge_word(b, size);
        if (chance(90)) reseal(b, size);
        break;
    default:
        break;
    }
    *n = size;
    return b;
}

/* ---- one case ----------------------------------------------------------------------- */

#define N_SAVED 3

static void run_case(unsigned long long seed)
{
    static const char *const categories[] = {"logEvents", "logStatusWarning", "logStatusError", "bogus"};
    FState saved[N_SAVED] = {NULL, NULL, NULL};
    Comp c;
    double t = 0.0;
    int ops, i;
    rng_state = seed;
    c = api_instantiate(chance(3) ? "{00000000-0000-0000-0000-000000000000}" : INSTANTIATION_TOKEN, chance(30));
    if (!c) return;
    for (ops = 1 + (int)pick(60); ops > 0; ops--) {
        const unsigned op = pick(24);
        unsigned vr[8];
        double x[8];
        int k[8];
        size_t n = pick(4), j;
        for (j = 0; j < n; j++) vr[j] = pick_vr();
        switch (op) {
        case 0: case 1: case 2: {   /* to step mode, the common path */
            t = chance(80) ? 0.0 : special_real(NULL);
            api_setup(c, t, chance(20), t + uniform(-1.0, 10.0));
            api_enter(c, t);
            if (chance(70)) api_exit(c);
            break;
        }
        case 3: api_setup(c, special_real(NULL), chance(50), special_real(NULL)); break;
        case 4: api_enter(c, special_real(NULL)); break;
        case 5: api_exit(c); break;
        case 6: case 7: {   /* set Reals, biased to real Real variables */
            for (j = 0; j < n; j++) {
                const VariableInfo *v = chance(80) ? pick_of_type(VAR_REAL) : info(vr[j]);
                if (v && chance(80)) vr[j] = v->vr;
                x[j] = special_real(info(vr[j]));
            }
            api_set_real(c, vr, n, chance(3) ? NULL : x);
            break;
        }
        case 8: {
            for (j = 0; j < n; j++) {
                const VariableInfo *v = chance(80) ? pick_of_type(VAR_INTEGER) : info(vr[j]);
                if (v && chance(80)) vr[j] = v->vr;
                k[j] = special_int(info(vr[j]));
            }
            api_set_int(c, vr, n, chance(3) ? NULL : k);
            break;
        }
        case 9: {
            for (j = 0; j < n; j++) {
                const VariableInfo *v = chance(80) ? pick_of_type(VAR_BOOLEAN) : info(vr[j]);
                if (v && chance(80)) vr[j] = v->vr;
                k[j] = (int)pick(2);
            }
            api_set_bool(c, vr, n, k);
            break;
        }
        case 10:
            if (chance(34)) api_get_real(c, vr, n, chance(3) ? NULL : x);
            else if (chance(50)) api_get_int(c, vr, n, k);
            else api_get_bool(c, vr, n, k);
            break;
        case 11: case 12: case 13: {   /* steps; h usually sane, sometimes odd */
            static const double odd[] = {0.0, -1e-3, 1e-300, 5e-324, 1e6, 1e300, -0.0, 1e-12};
            const double h = chance(80) ? (chance(50) ? 1e-3 : uniform(1e-6, 0.05)) : odd[pick(8)];
            int steps = 1 + (int)pick(20);
            for (; steps > 0; steps--) {
                double at = chance(95) ? t : (chance(50) ? special_real(NULL) : t + 1e-3);
                if (chance(2)) at = NAN;
                if (chance(2)) { api_step(c, at, chance(50) ? NAN : INFINITY); continue; }
                if (api_step(c, at, h) == FMI_OK) t = at + h;
                else break;
            }
            break;
        }
        case 14: api_terminate(c); break;
        case 15: if (api_reset(c) == FMI_OK) t = 0.0; break;
        case 16: {
            const size_t nc = pick(5);   /* 0 to 4 categories, the last one unknown */
            api_logging(c, (int)pick(2), nc, categories + pick((unsigned)(4 - nc + 1)));
            break;
        }
        case 17: {   /* get a state into a slot (reusing it or not) */
            i = (int)pick(N_SAVED);
            if (saved[i] && chance(50)) api_free_state(c, &saved[i]);
            api_get_state(c, &saved[i]);
            break;
        }
        case 18:
            i = (int)pick(N_SAVED);
            if (saved[i]) api_set_state(c, saved[i]);
            else if (chance(10)) api_set_state(c, NULL);
            break;
        case 19:
            i = (int)pick(N_SAVED);
            api_free_state(c, &saved[i]);
            break;
        case 20: {   /* a valid state's round trip through bytes must succeed */
            FState s = NULL, back = NULL;
            size_t size = 0;
            unsigned char *b;
            if (api_get_state(c, &s) != FMI_OK) break;
            if (api_state_size(c, s, &size) != FMI_OK || size == 0) fail("no size of a valid state");
            b = malloc(size);
            if (!b) abort();
            if (api_serialize(c, s, b, size) != FMI_OK) fail("a valid state did not serialize");
            if (chance(20)) api_serialize(c, s, b, pick((unsigned)size));   /* too small a buffer */
            if (api_deserialize(c, b, size, &back) != FMI_OK) fail("a valid serialized state was refused");
            if (api_set_state(c, back) != FMI_OK) fail("a valid deserialized state was refused by set");
            api_free_state(c, &back);
            api_free_state(c, &s);
            free(b);
            break;
        }
        case 21: case 22: {   /* forged bytes: deserialize (and set, if accepted) */
            FState s = NULL, back = NULL;
            size_t size = 0, fn = 0;
            unsigned char *b, *forged;
            if (api_get_state(c, &s) != FMI_OK) break;
            if (api_state_size(c, s, &size) != FMI_OK || size != state_size) fail("state size changed");
            b = malloc(size);
            if (!b) abort();
            api_serialize(c, s, b, size);
            forged = forge(b, &fn);
            if (api_deserialize(c, forged, fn, &back) == FMI_OK) {
                if (api_set_state(c, back) == FMI_OK) t = NAN;   /* unknown: steps use forged times too */
                api_free_state(c, &back);
            }
            free(forged);
            free(b);
            api_free_state(c, &s);
            break;
        }
        case 23: {   /* forged in-memory state (the same bytes as its serialized form): set */
            FState s = NULL;
            size_t fn = 0;
            unsigned char *b, *forged;
            if (api_get_state(c, &s) != FMI_OK) break;
            b = malloc(state_size);
            if (!b) abort();
            api_serialize(c, s, b, state_size);
            forged = forge(b, &fn);
            if (fn == state_size) {
                memcpy(s, forged, state_size);
                if (api_set_state(c, s) == FMI_OK) t = NAN;
            }
            free(forged);
            free(b);
            api_free_state(c, &s);
            break;
        }
        default: break;
        }
        if (isnan(t)) {   /* after a forged state was accepted: read the FMU's time where FMI 3 has it */
#if FUZZ_FMI == 3
            unsigned zero = 0;
            double now = 0.0;
            t = fmi3GetFloat64(c, &zero, 1, &now, 1) == fmi3OK ? now : 0.0;
#else
            t = 0.0;
#endif
        }
    }
    for (i = 0; i < N_SAVED; i++) api_free_state(c, &saved[i]);
    api_free(c);
}

/* ---- set-up and the case loop ------------------------------------------------------------ */

/* Find model_offset and state_size: a state whose first settable Real parameter holds a marker. */
static int probe(void)
{
    const double marker = 0.70710678118654757;
    size_t i;
    Comp c = api_instantiate(INSTANTIATION_TOKEN, 0);
    FState s = NULL;
    unsigned char *b;
    if (!c) return 0;
    for (i = 0; i < MODEL_N_VARIABLES; i++) {
        const VariableInfo *v = &MODEL_VARIABLE_TABLE[i];
        size_t at;
        if (v->type != VAR_REAL || v->causality != CAUSALITY_PARAMETER) continue;
        if (api_set_real(c, &v->vr, 1, &marker) != FMI_OK) continue;
        if (api_get_state(c, &s) != FMI_OK || api_state_size(c, s, &state_size) != FMI_OK) return 0;
        b = malloc(state_size);
        if (!b || api_serialize(c, s, b, state_size) != FMI_OK) return 0;
        for (at = 0; at + sizeof marker <= state_size; at++)
            if (memcmp(b + at, &marker, sizeof marker) == 0) break;
        free(b);
        api_free_state(c, &s);
        api_free(c);
        if (at + sizeof marker > state_size || at < v->offset) return 0;
        model_offset = at - v->offset;
        return 1;
    }
    api_free(c);
    return 0;
}

static int dump_state(const char *path)
{
    Comp c = api_instantiate(INSTANTIATION_TOKEN, 0);
    FState s = NULL;
    size_t size = 0;
    unsigned char *b;
    FILE *f;
    int k, ok;
    if (!c) return 1;
    api_setup(c, 0.0, 0, 0.0);
    api_enter(c, 0.0);
    api_exit(c);
    for (k = 0; k < 5; k++) api_step(c, k * 1e-3, 1e-3);
    if (api_get_state(c, &s) != FMI_OK || api_state_size(c, s, &size) != FMI_OK) return 1;
    b = malloc(size);
    f = fopen(path, "wb");
    ok = b && f && api_serialize(c, s, b, size) == FMI_OK && fwrite(b, 1, size, f) == size;
    if (f) fclose(f);
    free(b);
    api_free_state(c, &s);
    api_free(c);
    return ok ? 0 : 1;
}

static int load_foreign(const char *path)
{
    FILE *f = fopen(path, "rb");
    long n;
    if (!f || n_foreign >= 8) return 0;
    fseek(f, 0, SEEK_END);
    n = ftell(f);
    fseek(f, 0, SEEK_SET);
    foreign[n_foreign] = malloc(n > 0 ? (size_t)n : 1);
    if (!foreign[n_foreign] || fread(foreign[n_foreign], 1, (size_t)n, f) != (size_t)n) return 0;
    foreign_size[n_foreign++] = (size_t)n;
    fclose(f);
    return 1;
}

int main(int argc, char **argv)
{
    unsigned long long seed = 20261215, n_cases = 0, findings = 0, i;
    long replay = -1;
    unsigned timeout = 10;
    struct timespec t0, t1;
    int a;
    for (a = 1; a < argc; a++) {
        if (!strcmp(argv[a], "--dump-state") && a + 1 < argc) return dump_state(argv[++a]);
        else if (!strcmp(argv[a], "--cases") && a + 1 < argc) n_cases = strtoull(argv[++a], NULL, 10);
        else if (!strcmp(argv[a], "--seed") && a + 1 < argc) seed = strtoull(argv[++a], NULL, 10);
        else if (!strcmp(argv[a], "--timeout") && a + 1 < argc) timeout = (unsigned)strtoul(argv[++a], NULL, 10);
        else if (!strcmp(argv[a], "--verbose")) verbose = 1;
        else if (!strcmp(argv[a], "--case") && a + 1 < argc) replay = strtol(argv[++a], NULL, 10);
        else if (!strcmp(argv[a], "--foreign") && a + 1 < argc) {
            if (!load_foreign(argv[++a])) { fprintf(stderr, "cannot read %s\n", argv[a]); return 2; }
        } else {
            fprintf(stderr, "usage: %s --cases N [--seed S] [--timeout SEC] [--foreign FILE]... | --case I | "
                            "--dump-state FILE\n", argv[0]);
            return 2;
        }
    }
    if (!probe()) {
        fprintf(stderr, "%s: could not locate the model data in a serialized state\n", MODEL_NAME);
        return 2;
    }
    if (replay >= 0) {
        run_case(seed + (unsigned long long)replay);
        printf("case %ld of %s FMI %d: no finding\n", replay, MODEL_NAME, FUZZ_FMI);
        return 0;
    }
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (i = 0; i < n_cases; i++) {
        int status = 0;
        pid_t pid;
        fflush(stdout);
        fflush(stderr);
        pid = fork();
        if (pid < 0) { perror("fork"); return 2; }
        if (pid == 0) {
            alarm(timeout);   /* a hang ends the child with SIGALRM */
            run_case(seed + i);
            exit(0);          /* exit, not _exit: LeakSanitizer checks at exit */
        }
        if (waitpid(pid, &status, 0) < 0) { perror("waitpid"); return 2; }
        if (!(WIFEXITED(status) && WEXITSTATUS(status) == 0)) {
            findings++;
            if (WIFSIGNALED(status))
                fprintf(stderr, "FINDING %s FMI %d case %llu (--seed %llu --case %llu): %s\n", MODEL_NAME, FUZZ_FMI,
                        i, seed, i, WTERMSIG(status) == SIGALRM ? "timeout (hang)" : "killed by a signal");
            else
                fprintf(stderr, "FINDING %s FMI %d case %llu (--seed %llu --case %llu): exit status %d\n", MODEL_NAME,
                        FUZZ_FMI, i, seed, i, WEXITSTATUS(status));
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    printf("fuzz %s FMI %d: seed %llu, %llu cases, %llu findings, %.1f s\n", MODEL_NAME, FUZZ_FMI, seed, n_cases,
           findings, (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec));
    for (a = 0; a < n_foreign; a++) free(foreign[a]);
    return findings ? 1 : 0;
}
