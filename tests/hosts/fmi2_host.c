/*
 * A plain FMI 2.0 co-simulation host for the tests (tests/test_native_hosts.py): no Python in it.
 *
 *   fmi2_host SPEC OUT.csv
 *
 * SPEC is a text file, one directive per line, fields separated by TABs ('#' starts a comment):
 *   fmu       LABEL  BINARY                       dlopen BINARY (RTLD_NOW | RTLD_LOCAL)
 *   instance  NAME   LABEL  GUID  RESOURCE_URI  LOGGING(0|1)
 *   real|integer|boolean|string  NAME  VR  VALUE  set after fmi2SetupExperiment, before
 *                                                    fmi2EnterInitializationMode (start values,
 *                                                    and inputs held constant)
 *   connect   FROM  VR  TO  VR                     Real output -> Real input, Jacobi: every
 *                                                    step first reads all outputs, then sets
 *   record    NAME  VR  COLUMN                     a Real written to OUT.csv at every point
 *   getstring NAME  VR                             printed after initialisation
 *   state     NAME  STEP                           at that step: get, serialise, deserialise,
 *                                                    serialise again (equal?), set, free, each
 *                                                    status printed (an FMU may refuse them)
 *   unsupported NAME                               call the functions pythonfmu does not
 *                                                    implement and print their status
 *   reset     NAME                                 after the run: fmi2Reset, print the status
 *   parallel                                       (before the instances) instantiate them all
 *                                                    at once, one thread each, then step them
 *                                                    from the main thread
 *   run       START  STOP  STEP
 * OUT.csv: "time,COLUMN,..." then one row per communication point (t0 included), %.17g.
 * stdout: "log\tINSTANCE\tSTATUS\tCATEGORY\tMESSAGE" for every logger call (the message is
 * formatted with vsnprintf, as the standard says), "status\tNAME\tFUNCTION\tSTATUS" for the
 * calls of `state`, `unsupported` and `reset`, "string\tNAME\tVR\tVALUE" for getstring, and
 * "instantiate\tNAME\tNULL" when fmi2Instantiate fails.
 * Exit code: 0 after a clean run, 3 when an instantiation failed, 1 otherwise (message on stderr).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef const char *fmi2String;
typedef char fmi2Byte;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;
typedef struct {
    void (*logger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

typedef struct {
    char label[64];
    void *dll;
    fmi2Component (*instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions *,
                                 fmi2Boolean, fmi2Boolean);
    void (*free_instance)(fmi2Component);
    fmi2Status (*setup)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean, fmi2Real);
    fmi2Status (*enter_init)(fmi2Component);
    fmi2Status (*exit_init)(fmi2Component);
    fmi2Status (*terminate)(fmi2Component);
    fmi2Status (*reset)(fmi2Component);
    fmi2Status (*get_real)(fmi2Component, const fmi2ValueReference[], size_t, fmi2Real[]);
    fmi2Status (*set_real)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2Real[]);
    fmi2Status (*set_integer)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2Integer[]);
    fmi2Status (*set_boolean)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2Boolean[]);
    fmi2Status (*set_string)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2String[]);
    fmi2Status (*get_string)(fmi2Component, const fmi2ValueReference[], size_t, fmi2String[]);
    fmi2Status (*do_step)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
    fmi2Status (*get_state)(fmi2Component, fmi2FMUstate *);
    fmi2Status (*set_state)(fmi2Component, fmi2FMUstate);
    fmi2Status (*free_state)(fmi2Component, fmi2FMUstate *);
    fmi2Status (*state_size)(fmi2Component, fmi2FMUstate, size_t *);
    fmi2Status (*serialize)(fmi2Component, fmi2FMUstate, fmi2Byte[], size_t);
    fmi2Status (*deserialize)(fmi2Component, const fmi2Byte[], size_t, fmi2FMUstate *);
    fmi2Status (*directional)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2ValueReference[], size_t,
                              const fmi2Real[], fmi2Real[]);
    fmi2Status (*set_input_derivatives)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2Integer[],
                                        const fmi2Real[]);
    fmi2Status (*get_output_derivatives)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2Integer[],
                                         fmi2Real[]);
    fmi2Status (*cancel_step)(fmi2Component);
    fmi2Status (*get_status)(fmi2Component, const fmi2StatusKind, fmi2Status *);
    fmi2Status (*get_real_status)(fmi2Component, const fmi2StatusKind, fmi2Real *);
    fmi2Status (*get_integer_status)(fmi2Component, const fmi2StatusKind, fmi2Integer *);
    fmi2Status (*get_boolean_status)(fmi2Component, const fmi2StatusKind, fmi2Boolean *);
    fmi2Status (*get_string_status)(fmi2Component, const fmi2StatusKind, fmi2String *);
    fmi2Status (*set_debug_logging)(fmi2Component, fmi2Boolean, size_t, const fmi2String[]);
    const char *(*get_version)(void);
    const char *(*get_types_platform)(void);
} Fmu;

typedef struct {
    char name[64];
    Fmu *fmu;
    fmi2Component c;
    int state_step, unsupported, reset;
    char guid[256], uri[4096];
    int logging;
} Inst;

typedef struct { Inst *from, *to; fmi2ValueReference from_vr, to_vr; } Link;
typedef struct { Inst *inst; fmi2ValueReference vr; char column[64]; } Record;
typedef struct { Inst *inst; char kind; fmi2ValueReference vr; char value[1024]; } Start;

#define MAX 64
static Fmu fmus[MAX];
static Inst insts[MAX];
static Link links[MAX];
static Record records[MAX];
static Start starts[4 * MAX];
static Inst *getstrings[MAX];
static fmi2ValueReference getstring_vrs[MAX];
static int n_fmus, n_insts, n_links, n_records, n_starts, n_getstrings;

static void die(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fputc('\n', stderr);
    exit(1);
}

static const char *status_name(fmi2Status s)
{
    static const char *names[] = {"OK", "Warning", "Discard", "Error", "Fatal", "Pending"};
    return (unsigned)s < 6 ? names[s] : "?";
}

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    char text[16384];
    va_list ap;
    (void)env;
    va_start(ap, message);
    vsnprintf(text, sizeof text, message ? message : "(null)", ap);
    va_end(ap);
    for (char *p = text; *p; p++)
        if (*p == '\n' || *p == '\t') *p = ' ';
    printf("log\t%s\t%s\t%s\t%s\n", instance ? instance : "(null)", status_name(status),
           category ? category : "(null)", text);
    fflush(stdout);
}

static void check(fmi2Status s, const Inst *inst, const char *what)
{
    if (s != fmi2OK) die("%s: %s returned %s", inst->name, what, status_name(s));
}

static void *need(void *dll, const char *name)
{
    void *f = dlsym(dll, name);
    if (!f) die("%s is not exported", name);
    return f;
}

static Fmu *fmu_named(const char *label)
{
    for (int i = 0; i < n_fmus; i++)
        if (strcmp(fmus[i].label, label) == 0) return &fmus[i];
    die("unknown fmu %s", label);
    return NULL;
}

static Inst *inst_named(const char *name)
{
    for (int i = 0; i < n_insts; i++)
        if (strcmp(insts[i].name, name) == 0) return &insts[i];
    die("unknown instance %s", name);
    return NULL;
}

static void load(Fmu *f, const char *binary)
{
    f->dll = dlopen(binary, RTLD_NOW | RTLD_LOCAL);
    if (!f->dll) die("dlopen %s: %s", binary, dlerror());
#define LOAD(field, name) *(void **)&f->field = need(f->dll, name)
    LOAD(instantiate, "fmi2Instantiate");
    LOAD(free_instance, "fmi2FreeInstance");
    LOAD(setup, "fmi2SetupExperiment");
    LOAD(enter_init, "fmi2EnterInitializationMode");
    LOAD(exit_init, "fmi2ExitInitializationMode");
    LOAD(terminate, "fmi2Terminate");
    LOAD(reset, "fmi2Reset");
    LOAD(get_real, "fmi2GetReal");
    LOAD(set_real, "fmi2SetReal");
    LOAD(set_integer, "fmi2SetInteger");
    LOAD(set_boolean, "fmi2SetBoolean");
    LOAD(set_string, "fmi2SetString");
    LOAD(get_string, "fmi2GetString");
    LOAD(do_step, "fmi2DoStep");
    LOAD(get_state, "fmi2GetFMUstate");
    LOAD(set_state, "fmi2SetFMUstate");
    LOAD(free_state, "fmi2FreeFMUstate");
    LOAD(state_size, "fmi2SerializedFMUstateSize");
    LOAD(serialize, "fmi2SerializeFMUstate");
    LOAD(deserialize, "fmi2DeSerializeFMUstate");
    LOAD(directional, "fmi2GetDirectionalDerivative");
    LOAD(set_input_derivatives, "fmi2SetRealInputDerivatives");
    LOAD(get_output_derivatives, "fmi2GetRealOutputDerivatives");
    LOAD(cancel_step, "fmi2CancelStep");
    LOAD(get_status, "fmi2GetStatus");
    LOAD(get_real_status, "fmi2GetRealStatus");
    LOAD(get_integer_status, "fmi2GetIntegerStatus");
    LOAD(get_boolean_status, "fmi2GetBooleanStatus");
    LOAD(get_string_status, "fmi2GetStringStatus");
    LOAD(set_debug_logging, "fmi2SetDebugLogging");
    LOAD(get_version, "fmi2GetVersion");
    LOAD(get_types_platform, "fmi2GetTypesPlatform");
#undef LOAD
    if (strcmp(f->get_version(), "2.0") != 0 || strcmp(f->get_types_platform(), "default") != 0)
        die("%s: fmi2GetVersion %s, fmi2GetTypesPlatform %s", binary, f->get_version(), f->get_types_platform());
}

static void report(const Inst *inst, const char *function, fmi2Status s)
{
    printf("status\t%s\t%s\t%s\n", inst->name, function, status_name(s));
    fflush(stdout);
}

static void state_round_trip(Inst *inst)
{
    Fmu *f = inst->fmu;
    fmi2FMUstate state = NULL, copy = NULL;
    size_t size = 0, size2 = 0;
    report(inst, "fmi2GetFMUstate", f->get_state(inst->c, &state));
    report(inst, "fmi2SerializedFMUstateSize", f->state_size(inst->c, state, &size));
    fmi2Byte *bytes = malloc(size + 1), *bytes2 = NULL;
    report(inst, "fmi2SerializeFMUstate", f->serialize(inst->c, state, bytes, size));
    report(inst, "fmi2DeSerializeFMUstate", f->deserialize(inst->c, bytes, size, &copy));
    report(inst, "fmi2SerializedFMUstateSize(copy)", f->state_size(inst->c, copy, &size2));
    bytes2 = malloc(size2 + 1);
    report(inst, "fmi2SerializeFMUstate(copy)", f->serialize(inst->c, copy, bytes2, size2));
    printf("state\t%s\t%zu\t%s\n", inst->name, size,
           size > 0 && size == size2 && memcmp(bytes, bytes2, size) == 0 ? "equal" : "different");
    report(inst, "fmi2SetFMUstate", f->set_state(inst->c, copy));
    report(inst, "fmi2FreeFMUstate", f->free_state(inst->c, &state));
    report(inst, "fmi2FreeFMUstate(copy)", f->free_state(inst->c, &copy));
    free(bytes);
    free(bytes2);
}

static void call_unsupported(Inst *inst)
{
    Fmu *f = inst->fmu;
    fmi2ValueReference vr = 0;
    fmi2Real r = 0.0;
    fmi2Integer order = 1, i = 0;
    fmi2Boolean b = 0;
    fmi2Status st = fmi2OK;
    fmi2String s = NULL;
    fmi2String categories[] = {"logStatusError"};
    report(inst, "fmi2GetDirectionalDerivative", f->directional(inst->c, &vr, 1, &vr, 1, &r, &r));
    report(inst, "fmi2SetRealInputDerivatives", f->set_input_derivatives(inst->c, &vr, 1, &order, &r));
    report(inst, "fmi2GetRealOutputDerivatives", f->get_output_derivatives(inst->c, &vr, 1, &order, &r));
    report(inst, "fmi2CancelStep", f->cancel_step(inst->c));
    report(inst, "fmi2GetStatus", f->get_status(inst->c, fmi2DoStepStatus, &st));
    report(inst, "fmi2GetRealStatus", f->get_real_status(inst->c, fmi2LastSuccessfulTime, &r));
    printf("lastSuccessfulTime\t%s\t%.17g\n", inst->name, r);
    report(inst, "fmi2GetIntegerStatus", f->get_integer_status(inst->c, fmi2DoStepStatus, &i));
    report(inst, "fmi2GetBooleanStatus", f->get_boolean_status(inst->c, fmi2Terminated, &b));
    report(inst, "fmi2GetStringStatus", f->get_string_status(inst->c, fmi2DoStepStatus, &s));
    report(inst, "fmi2SetDebugLogging", f->set_debug_logging(inst->c, 1, 1, categories));
}

static fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
static pthread_barrier_t barrier;

static void instantiate(Inst *inst)
{
    inst->c = inst->fmu->instantiate(inst->name, fmi2CoSimulation, inst->guid, inst->uri, &callbacks, 0,
                                     inst->logging);
}

static void *instantiate_thread(void *arg)
{
    pthread_barrier_wait(&barrier); /* all threads call fmi2Instantiate at once */
    instantiate(arg);
    return NULL;
}

static char *field(char **cursor)
{
    char *start = *cursor;
    if (!start) return NULL;
    char *tab = strchr(start, '\t');
    if (tab) {
        *tab = '\0';
        *cursor = tab + 1;
    } else {
        *cursor = NULL;
    }
    return start;
}

int main(int argc, char **argv)
{
    if (argc != 3) die("usage: %s SPEC OUT.csv", argv[0]);
    FILE *spec = fopen(argv[1], "r");
    if (!spec) die("cannot open %s", argv[1]);
    double start = 0.0, stop = 0.0, step = 0.0;
    char line[8192];
    int have_run = 0, parallel = 0;
    while (fgets(line, sizeof line, spec)) {
        line[strcspn(line, "\r\n")] = '\0';
        if (!line[0] || line[0] == '#') continue;
        char *cursor = line, *kind = field(&cursor);
        char *a = field(&cursor), *b = field(&cursor), *c = field(&cursor), *d = field(&cursor), *e = field(&cursor);
        if (strcmp(kind, "fmu") == 0 && a && b) {
            Fmu *f = &fmus[n_fmus++];
            snprintf(f->label, sizeof f->label, "%s", a);
            load(f, b);
        } else if (strcmp(kind, "instance") == 0 && e) {
            Inst *inst = &insts[n_insts++];
            snprintf(inst->name, sizeof inst->name, "%s", a);
            inst->fmu = fmu_named(b);
            inst->state_step = -1;
            snprintf(inst->guid, sizeof inst->guid, "%s", c);
            snprintf(inst->uri, sizeof inst->uri, "%s", d);
            inst->logging = atoi(e);
            if (!parallel) {
                instantiate(inst);
                if (!inst->c) {
                    printf("instantiate\t%s\tNULL\n", inst->name);
                    return 3;
                }
            }
        } else if (strcmp(kind, "parallel") == 0) {
            parallel = 1;
        } else if ((strcmp(kind, "real") == 0 || strcmp(kind, "integer") == 0 || strcmp(kind, "boolean") == 0 ||
                    strcmp(kind, "string") == 0) && c) {
            Start *s = &starts[n_starts++];
            s->inst = inst_named(a);
            s->kind = kind[0];
            s->vr = (fmi2ValueReference)strtoul(b, NULL, 10);
            snprintf(s->value, sizeof s->value, "%s", c);
        } else if (strcmp(kind, "connect") == 0 && d) {
            Link *l = &links[n_links++];
            l->from = inst_named(a);
            l->from_vr = (fmi2ValueReference)strtoul(b, NULL, 10);
            l->to = inst_named(c);
            l->to_vr = (fmi2ValueReference)strtoul(d, NULL, 10);
        } else if (strcmp(kind, "record") == 0 && c) {
            Record *r = &records[n_records++];
            r->inst = inst_named(a);
            r->vr = (fmi2ValueReference)strtoul(b, NULL, 10);
            snprintf(r->column, sizeof r->column, "%s", c);
        } else if (strcmp(kind, "getstring") == 0 && b) {
            getstrings[n_getstrings] = inst_named(a);
            getstring_vrs[n_getstrings++] = (fmi2ValueReference)strtoul(b, NULL, 10);
        } else if (strcmp(kind, "state") == 0 && b) {
            inst_named(a)->state_step = atoi(b);
        } else if (strcmp(kind, "unsupported") == 0 && a) {
            inst_named(a)->unsupported = 1;
        } else if (strcmp(kind, "reset") == 0 && a) {
            inst_named(a)->reset = 1;
        } else if (strcmp(kind, "run") == 0 && c) {
            start = strtod(a, NULL);
            stop = strtod(b, NULL);
            step = strtod(c, NULL);
            have_run = 1;
        } else {
            die("bad line: %s", line);
        }
    }
    fclose(spec);
    if (!have_run) die("no run line");
    if (parallel) {
        pthread_t threads[MAX];
        pthread_barrier_init(&barrier, NULL, (unsigned)n_insts);
        for (int i = 0; i < n_insts; i++)
            if (pthread_create(&threads[i], NULL, instantiate_thread, &insts[i]) != 0) die("pthread_create");
        for (int i = 0; i < n_insts; i++) pthread_join(threads[i], NULL);
        pthread_barrier_destroy(&barrier);
        for (int i = 0; i < n_insts; i++)
            if (!insts[i].c) {
                printf("instantiate\t%s\tNULL\n", insts[i].name);
                return 3;
            }
    }

    for (int i = 0; i < n_insts; i++)
        check(insts[i].fmu->setup(insts[i].c, 0, 0.0, start, 1, stop), &insts[i], "fmi2SetupExperiment");
    for (int i = 0; i < n_starts; i++) {
        Start *s = &starts[i];
        Fmu *f = s->inst->fmu;
        if (s->kind == 'r') {
            fmi2Real v = strtod(s->value, NULL);
            check(f->set_real(s->inst->c, &s->vr, 1, &v), s->inst, "fmi2SetReal");
        } else if (s->kind == 'i') {
            fmi2Integer v = atoi(s->value);
            check(f->set_integer(s->inst->c, &s->vr, 1, &v), s->inst, "fmi2SetInteger");
        } else if (s->kind == 'b') {
            fmi2Boolean v = atoi(s->value) != 0;
            check(f->set_boolean(s->inst->c, &s->vr, 1, &v), s->inst, "fmi2SetBoolean");
        } else {
            fmi2String v = s->value;
            check(f->set_string(s->inst->c, &s->vr, 1, &v), s->inst, "fmi2SetString");
        }
    }
    for (int i = 0; i < n_insts; i++)
        check(insts[i].fmu->enter_init(insts[i].c), &insts[i], "fmi2EnterInitializationMode");
    for (int i = 0; i < n_insts; i++)
        check(insts[i].fmu->exit_init(insts[i].c), &insts[i], "fmi2ExitInitializationMode");
    for (int i = 0; i < n_getstrings; i++) {
        fmi2String value = NULL;
        check(getstrings[i]->fmu->get_string(getstrings[i]->c, &getstring_vrs[i], 1, &value), getstrings[i],
              "fmi2GetString");
        printf("string\t%s\t%u\t%s\n", getstrings[i]->name, getstring_vrs[i], value ? value : "(null)");
    }

    FILE *out = fopen(argv[2], "w");
    if (!out) die("cannot write %s", argv[2]);
    fprintf(out, "time");
    for (int i = 0; i < n_records; i++) fprintf(out, ",%s", records[i].column);
    fprintf(out, "\n");
    long n = (long)((stop - start) / step + 0.5);
    fmi2Real values[MAX];
    for (long k = 0;; k++) {
        double t = start + (double)k * step;
        fprintf(out, "%.17g", t);
        for (int i = 0; i < n_records; i++) {
            fmi2Real v;
            check(records[i].inst->fmu->get_real(records[i].inst->c, &records[i].vr, 1, &v), records[i].inst,
                  "fmi2GetReal");
            fprintf(out, ",%.17g", v);
        }
        fprintf(out, "\n");
        if (k == n) break;
        for (int i = 0; i < n_links; i++)
            check(links[i].from->fmu->get_real(links[i].from->c, &links[i].from_vr, 1, &values[i]), links[i].from,
                  "fmi2GetReal");
        for (int i = 0; i < n_links; i++)
            check(links[i].to->fmu->set_real(links[i].to->c, &links[i].to_vr, 1, &values[i]), links[i].to,
                  "fmi2SetReal");
        for (int i = 0; i < n_insts; i++) {
            if (insts[i].state_step == k) state_round_trip(&insts[i]);
            check(insts[i].fmu->do_step(insts[i].c, t, step, 1), &insts[i], "fmi2DoStep");
        }
    }
    fclose(out);
    for (int i = 0; i < n_insts; i++) {
        if (insts[i].unsupported) call_unsupported(&insts[i]);
        check(insts[i].fmu->terminate(insts[i].c), &insts[i], "fmi2Terminate");
        if (insts[i].reset) report(&insts[i], "fmi2Reset", insts[i].fmu->reset(insts[i].c));
    }
    for (int i = 0; i < n_insts; i++) insts[i].fmu->free_instance(insts[i].c);
    for (int i = 0; i < n_fmus; i++) dlclose(fmus[i].dll);
    return 0;
}
