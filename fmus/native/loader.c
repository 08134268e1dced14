/*
 * teleop FMU loader: binaries/linux64/<modelIdentifier>.so of every FMU built by this project.
 *
 * pythonfmu's own library (moved beside this one, name in teleop-fmu-loader.cfg) does not link
 * libpython and takes its standard library from whatever Python the process finds, so on its
 * own it loads only into a process that already runs Python.  This library makes the FMU
 * loadable by any FMI 2.0 host.  On the first fmi2Instantiate it
 *   1. uses the interpreter of the process if there is one (fmpy, libcosimpy, ecospy hosts);
 *   2. otherwise loads libpython with RTLD_NOW | RTLD_GLOBAL (TELEOP_FMU_LIBPYTHON, else the one
 *      recorded at install time, else a search of the usual places) and initialises it pointed
 *      at the home of the Python the FMU was built with (TELEOP_FMU_PYTHONHOME overrides): an
 *      isolated configuration, so the host's PATH, PYTHONHOME and PYTHONPATH do not matter and
 *      the host's environment is not modified; then releases the GIL (pythonfmu takes it with
 *      PyGILState_Ensure on every call, from whatever thread calls);
 *   3. dlopens pythonfmu's library and forwards every FMI 2.0 function to it, but for
 *      fmi2SetReal and fmi2GetReal, which call the model's Python code directly where they can
 *      (take_fast: pythonfmu's overhead per call is about a third of a small model's step).
 * Before pythonfmu sees an instantiation it turns the resource location (file:/abs,
 * file:///abs, file://localhost/abs, percent-encoded) into a plain path and checks it, checks
 * the GUID against the FMU's modelDescription.xml, and it keeps pythonfmu's logging on so that
 * errors (a Python exception that stops the model from starting, say) always reach the host's
 * logger; other messages are passed on only as the host's logging settings ask.
 *
 * It enforces FMI 2.0's co-simulation state machine (section 4.2.4) before pythonfmu sees a call:
 * a call outside the states it is allowed in, fmi2DoStep with a step that is not positive and
 * finite or from a time that is not the FMU's, a setter on a variable that cannot be set now
 * (an output; a fixed parameter after initialisation; the set lists come from the model
 * description, recorded at install) or a non-finite Real are answered fmi2Error with a message
 * naming the call, the state and what is allowed, and have no effect.  The FMU state functions
 * answer fmi2Error (canGetAndSetFMUstate is false).
 *
 * Threads: a host thread that is not a Python thread gets a Python thread state on its first
 * call, kept (adopt_thread; pythonfmu would otherwise create and destroy one per call);
 * fmi2Instantiate runs one at a time in the process, whatever FMU (instantiate_lock; pythonfmu's
 * is not safe against a concurrent one); the copies of this library starting Python at once
 * serialise on a lock of the libpython file.
 *
 * The interpreter is never finalised: several FMUs (each with its own copy of this library)
 * may share it, and any of them may be unloaded first.  stdio is unbuffered, so nothing that
 * Python code prints is lost at exit.  pythonfmu's own static state is released before its
 * destructors run (release_pythonfmu_state: they would touch freed memory at exit).
 *
 * What it shares with the FMI 3.0 front (loader3.c) is in core.h.
 *
 * Build: cc -shared -fPIC -fvisibility=hidden -Wl,-Bsymbolic -Wl,-z,defs [-DTELEOP_WITH_PYTHON_H
 * -I<include dir of the Python the FMUs are built with>] loader.c -ldl -lpthread
 * (python -m fmus.native.install does it).  With Python.h the loader initialises a libpython
 * of the same major.minor through PyConfig; any other version (only when TELEOP_FMU_LIBPYTHON
 * asks for it) through the older, version-independent API.  No Python function is linked:
 * all of them are looked up at run time.
 */
#define BINARY_FOLDER "linux64"
#include "core.h"

/* ---- FMI 2.0 types (fmi2TypesPlatform.h, fmi2FunctionTypes.h), written for this file ---- */
typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
#define fmi2True 1
#define fmi2False 0

typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;

typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef void *(*fmi2CallbackAllocateMemory)(size_t, size_t);
typedef void (*fmi2CallbackFreeMemory)(void *);
typedef void (*fmi2StepFinished)(fmi2ComponentEnvironment, fmi2Status);

typedef struct {
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocateMemory;
    fmi2CallbackFreeMemory freeMemory;
    fmi2StepFinished stepFinished;
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

/* ---- the functions of pythonfmu's library ---------------------------------------------------- */
#define FMI2_FUNCTIONS(X)                                                                          \
    X(const char *, GetTypesPlatform, (void))                                                      \
    X(const char *, GetVersion, (void))                                                            \
    X(fmi2Status, SetDebugLogging, (fmi2Component, fmi2Boolean, size_t, const fmi2String[]))       \
    X(fmi2Component, Instantiate,                                                                  \
      (fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions *, fmi2Boolean,  \
       fmi2Boolean))                                                                               \
    X(void, FreeInstance, (fmi2Component))                                                         \
    X(fmi2Status, SetupExperiment, (fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean,   \
                                    fmi2Real))                                                     \
    X(fmi2Status, EnterInitializationMode, (fmi2Component))                                        \
    X(fmi2Status, ExitInitializationMode, (fmi2Component))                                         \
    X(fmi2Status, Terminate, (fmi2Component))                                                      \
    X(fmi2Status, Reset, (fmi2Component))                                                          \
    X(fmi2Status, GetReal, (fmi2Component, const fmi2ValueReference[], size_t, fmi2Real[]))        \
    X(fmi2Status, GetInteger, (fmi2Component, const fmi2ValueReference[], size_t, fmi2Integer[]))  \
    X(fmi2Status, GetBoolean, (fmi2Component, const fmi2ValueReference[], size_t, fmi2Boolean[]))  \
    X(fmi2Status, GetString, (fmi2Component, const fmi2ValueReference[], size_t, fmi2String[]))    \
    X(fmi2Status, SetReal, (fmi2Component, const fmi2ValueReference[], size_t, const fmi2Real[]))  \
    X(fmi2Status, SetInteger,                                                                      \
      (fmi2Component, const fmi2ValueReference[], size_t, const fmi2Integer[]))                    \
    X(fmi2Status, SetBoolean,                                                                      \
      (fmi2Component, const fmi2ValueReference[], size_t, const fmi2Boolean[]))                    \
    X(fmi2Status, SetString, (fmi2Component, const fmi2ValueReference[], size_t, const fmi2String[])) \
    X(fmi2Status, GetFMUstate, (fmi2Component, fmi2FMUstate *))                                    \
    X(fmi2Status, SetFMUstate, (fmi2Component, fmi2FMUstate))                                      \
    X(fmi2Status, FreeFMUstate, (fmi2Component, fmi2FMUstate *))                                   \
    X(fmi2Status, SerializedFMUstateSize, (fmi2Component, fmi2FMUstate, size_t *))                 \
    X(fmi2Status, SerializeFMUstate, (fmi2Component, fmi2FMUstate, fmi2Byte[], size_t))            \
    X(fmi2Status, DeSerializeFMUstate, (fmi2Component, const fmi2Byte[], size_t, fmi2FMUstate *))  \
    X(fmi2Status, GetDirectionalDerivative,                                                        \
      (fmi2Component, const fmi2ValueReference[], size_t, const fmi2ValueReference[], size_t,     \
       const fmi2Real[], fmi2Real[]))                                                              \
    X(fmi2Status, SetRealInputDerivatives,                                                         \
      (fmi2Component, const fmi2ValueReference[], size_t, const fmi2Integer[], const fmi2Real[]))  \
    X(fmi2Status, GetRealOutputDerivatives,                                                        \
      (fmi2Component, const fmi2ValueReference[], size_t, const fmi2Integer[], fmi2Real[]))        \
    X(fmi2Status, DoStep, (fmi2Component, fmi2Real, fmi2Real, fmi2Boolean))                        \
    X(fmi2Status, CancelStep, (fmi2Component))                                                     \
    X(fmi2Status, GetStatus, (fmi2Component, const fmi2StatusKind, fmi2Status *))                  \
    X(fmi2Status, GetRealStatus, (fmi2Component, const fmi2StatusKind, fmi2Real *))                \
    X(fmi2Status, GetIntegerStatus, (fmi2Component, const fmi2StatusKind, fmi2Integer *))          \
    X(fmi2Status, GetBooleanStatus, (fmi2Component, const fmi2StatusKind, fmi2Boolean *))          \
    X(fmi2Status, GetStringStatus, (fmi2Component, const fmi2StatusKind, fmi2String *))

#define DECLARE_POINTER(ret, name, args) ret(*name) args;
static struct {
    FMI2_FUNCTIONS(DECLARE_POINTER)
} P;
#undef DECLARE_POINTER

/* ---- one instance: pythonfmu's component and what the host gave --------------------------- */
typedef struct {
    unsigned magic;
    fmi2Component inner;
    fmi2CallbackFunctions host;   /* the host's callbacks */
    fmi2CallbackFunctions mine;   /* given to pythonfmu: our logger, the rest the host's */
    Logging logging;              /* the host's loggingOn / fmi2SetDebugLogging */
    char *name;
    void *set_real, *get_real, *do_step, *messages;   /* the model's, for the fast path (take_fast); NULL: none */
    int state;                    /* State, below */
    int setup_done;               /* fmi2SetupExperiment called since instantiation or reset */
    double time;                  /* the FMU's time: the start time, then the end of the last step */
    int logged;                   /* the worst status the model logged in the current call (see moved) */
} Instance;

static const char *category_of(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* The FMI logger's message is a printf format: a '%' in a text becomes "%%". */
static void deliver(const fmi2CallbackFunctions *f, fmi2String instance, fmi2Status status,
                    fmi2String category, const char *message)
{
    if (!f || !f->logger) return;
    size_t n = 0;
    for (const char *p = message; *p; p++) n += (*p == '%') ? 2 : 1;
    char *escaped = malloc(n + 1);
    if (!escaped) return;
    char *q = escaped;
    for (const char *p = message; *p; p++) {
        *q++ = *p;
        if (*p == '%') *q++ = '%';
    }
    *q = '\0';
    f->logger(f->componentEnvironment, instance ? instance : "", status,
              category ? category : category_of(status), escaped);
    free(escaped);
}

static void say(const fmi2CallbackFunctions *f, fmi2String instance, fmi2Status status, const char *fmt, ...)
    __attribute__((format(printf, 4, 5)));
static void say(const fmi2CallbackFunctions *f, fmi2String instance, fmi2Status status, const char *fmt, ...)
{
    char buffer[8192];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buffer, sizeof buffer, fmt, ap);
    va_end(ap);
    deliver(f, instance, status, NULL, buffer);
}

/* pythonfmu calls this with the message as plain text (it formats nothing). */
static void forward_log(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    Instance *inst = env;
    if (!inst || !message) return;
    int wanted = status == fmi2Warning || status == fmi2Discard || status == fmi2Error || status == fmi2Fatal;
    if (!wanted) wanted = logging_wants(&inst->logging, category);
    if ((int)status > inst->logged) inst->logged = status;
    if (wanted) deliver(&inst->host, instance, status, category, message);
}

static int resolve_functions(void *library, const char *path, Text *err)
{
#define RESOLVE(ret, name, args) *(void **)&P.name = dlsym(library, "fmi2" #name);
    FMI2_FUNCTIONS(RESOLVE)
#undef RESOLVE
    if (!P.Instantiate || !P.FreeInstance) {
        text_add(err, "%s is not an FMI 2.0 library (no fmi2Instantiate/fmi2FreeInstance)", path);
        return 0;
    }
    return 1;
}

/* ---- fmi2SetReal and fmi2GetReal without pythonfmu's overhead -------------------------------------
 * pythonfmu's fmi2SetReal/fmi2GetReal build every value reference and value with Py_BuildValue,
 * look the method up by name and scan the model's log queue with three new strings at every
 * call: about 2 us each, a third of a small model's step.  An FMU of this project names its
 * Python slave to the loader when the slave is made (a weak reference in sys.FAST_ATTRIBUTE,
 * fmus/fmisupport/__init__.py), the loader takes its set_real, get_real and log queue right after
 * pythonfmu's fmi2Instantiate, and calls them itself.  Anything unusual goes through pythonfmu
 * as before: a Python exception (the call is repeated there, and pythonfmu reports it as it always
 * does: set_real and get_real have no effect beyond setting and reading the values), or a
 * message waiting in the log queue (which pythonfmu's repeated call delivers).  fmi2DoStep calls
 * the slave's do_step the same way (pythonfmu's costs about 2 us more a step); a step cannot be
 * repeated, so the messages it logged are delivered by a pythonfmu call that does nothing else
 * (fmi2GetReal of no variables), and a Python exception, which this project's models never raise
 * (they log and return), is answered fmi2Error with its text.  fmi2Reset (a new Python slave: the
 * fast path is taken again) and the rest stay pythonfmu's. */
#define FAST_ATTRIBUTE "_teleop_fmu_new_slave"

static struct {
    int ready;   /* 1: resolved, -1: some function is missing (no fast path) */
    int (*ensure)(void);
    void (*release)(int);
    void *(*sys_get)(const char *);
    int (*sys_set)(const char *, void *);
    void *(*weak_get)(void *);
    void *(*get_attr)(void *, const char *);
    const char *(*utf8)(void *);
    void *(*tuple_new)(ssize_t);
    int (*tuple_set)(void *, ssize_t, void *);
    void *(*long_from)(unsigned long);
    void *(*float_from)(double);
    double (*float_as)(void *);
    void *(*call)(void *, ...);
    ssize_t (*list_size)(void *);
    void *(*list_get)(void *, ssize_t);
    void *(*err_occurred)(void);
    void (*err_clear)(void);
    void (*err_fetch)(void **, void **, void **);
    void *(*str)(void *);
    int (*is_true)(void *);
    void (*decref)(void *);
    void *none;
} Py;

static int resolve_py(void)
{
    if (Py.ready) return Py.ready > 0;
#define PY(field, name) *(void **)&Py.field = dlsym(RTLD_DEFAULT, name)
    PY(ensure, "PyGILState_Ensure"); PY(release, "PyGILState_Release");
    PY(sys_get, "PySys_GetObject"); PY(sys_set, "PySys_SetObject"); PY(weak_get, "PyWeakref_GetObject");
    PY(get_attr, "PyObject_GetAttrString"); PY(utf8, "PyUnicode_AsUTF8");
    PY(tuple_new, "PyTuple_New"); PY(tuple_set, "PyTuple_SetItem"); PY(long_from, "PyLong_FromUnsignedLong");
    PY(float_from, "PyFloat_FromDouble"); PY(float_as, "PyFloat_AsDouble"); PY(call, "PyObject_CallFunctionObjArgs");
    PY(list_size, "PyList_Size"); PY(list_get, "PyList_GetItem");
    PY(err_occurred, "PyErr_Occurred"); PY(err_clear, "PyErr_Clear"); PY(decref, "Py_DecRef");
    PY(err_fetch, "PyErr_Fetch"); PY(str, "PyObject_Str"); PY(is_true, "PyObject_IsTrue");
    PY(none, "_Py_NoneStruct");
#undef PY
    int ok = Py.ensure && Py.release && Py.sys_get && Py.sys_set && Py.weak_get && Py.get_attr && Py.utf8 &&
             Py.tuple_new && Py.tuple_set && Py.long_from && Py.float_from && Py.float_as && Py.call &&
             Py.list_size && Py.list_get && Py.err_occurred && Py.err_clear && Py.decref && Py.none &&
             Py.err_fetch && Py.str && Py.is_true;
    Py.ready = ok ? 1 : -1;
    return ok;
}

static void decref(void *o) { if (o) Py.decref(o); }

static void drop_fast(Instance *inst)
{
    decref(inst->set_real); decref(inst->get_real); decref(inst->do_step); decref(inst->messages);
    inst->set_real = inst->get_real = inst->do_step = inst->messages = NULL;
}

/* with the GIL: the slave just made for `inst` (FAST_ATTRIBUTE), if it is this instance's */
static void take_fast(Instance *inst)
{
    void *ref = Py.sys_get(FAST_ATTRIBUTE);   /* borrowed; NULL without an exception when absent */
    void *slave = ref ? Py.weak_get(ref) : NULL;   /* borrowed; None when gone */
    void *name = slave && slave != Py.none ? Py.get_attr(slave, "instance_name") : NULL;
    const char *text = name ? Py.utf8(name) : NULL;
    if (text && inst->name && strcmp(text, inst->name) == 0) {
        inst->set_real = Py.get_attr(slave, "set_real");
        inst->get_real = Py.get_attr(slave, "get_real");
        inst->do_step = Py.get_attr(slave, "do_step");
        inst->messages = Py.get_attr(slave, "log_queue");
        if (!inst->set_real || !inst->get_real || !inst->do_step || !inst->messages ||
            Py.list_size(inst->messages) < 0)
            drop_fast(inst);
    }
    decref(name);
    if (Py.err_occurred()) Py.err_clear();   /* no fast path, nothing else lost */
    if (ref && Py.sys_set(FAST_ATTRIBUTE, NULL) != 0) Py.err_clear();
}

/* after pythonfmu made a (new) Python slave for inst; any thread */
static void refresh_fast(Instance *inst)
{
    if (!resolve_py()) return;
    int gil = Py.ensure();
    drop_fast(inst);
    take_fast(inst);
    Py.release(gil);
}

static void release_fast(Instance *inst)
{
    if (!inst->set_real && !inst->get_real && !inst->do_step && !inst->messages) return;
    int gil = Py.ensure();
    drop_fast(inst);
    Py.release(gil);
}

static void *references(const fmi2ValueReference vr[], size_t nvr)
{
    void *refs = Py.tuple_new((ssize_t)nvr);
    for (size_t i = 0; refs && i < nvr; i++) {
        void *v = Py.long_from(vr[i]);
        if (!v || Py.tuple_set(refs, (ssize_t)i, v) != 0) {
            decref(refs);
            return NULL;
        }
    }
    return refs;
}

/* 1: done; 0: not done, the caller asks pythonfmu */
static int fast_set_real(Instance *inst, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    int gil = Py.ensure();
    void *refs = references(vr, nvr), *values = refs ? Py.tuple_new((ssize_t)nvr) : NULL;
    for (size_t i = 0; values && i < nvr; i++) {
        void *v = Py.float_from(value[i]);
        if (!v || Py.tuple_set(values, (ssize_t)i, v) != 0) {
            decref(values);
            values = NULL;
        }
    }
    void *result = values ? Py.call(inst->set_real, refs, values, NULL) : NULL;
    int done = result && Py.list_size(inst->messages) == 0;
    if (!result) Py.err_clear();
    decref(result); decref(values); decref(refs);
    Py.release(gil);
    return done;
}

static int fast_get_real(Instance *inst, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    int gil = Py.ensure();
    void *refs = references(vr, nvr);
    void *result = refs ? Py.call(inst->get_real, refs, NULL) : NULL;
    int done = result && Py.list_size(result) == (ssize_t)nvr;
    for (size_t i = 0; done && i < nvr; i++) {
        value[i] = Py.float_as(Py.list_get(result, (ssize_t)i));
        done = !(value[i] == -1.0 && Py.err_occurred());
    }
    done = done && Py.list_size(inst->messages) == 0;
    if (!done) Py.err_clear();
    decref(result); decref(refs);
    Py.release(gil);
    return done;
}

/* the slave's do_step(t, h): fmi2OK (done), fmi2Discard or fmi2Error (a Python exception, said) */
static fmi2Status fast_do_step(Instance *inst, double t, double h)
{
    int gil = Py.ensure();
    void *time = Py.float_from(t), *step = time ? Py.float_from(h) : NULL;
    void *result = step ? Py.call(inst->do_step, time, step, NULL) : NULL;
    int done = result ? Py.is_true(result) : -1;
    char why[512] = "";
    if (done < 0) {
        void *type = NULL, *value = NULL, *trace = NULL;
        Py.err_fetch(&type, &value, &trace);
        void *text = value ? Py.str(value) : NULL;
        const char *utf8 = text ? Py.utf8(text) : NULL;
        snprintf(why, sizeof why, "%s", utf8 ? utf8 : "(no message)");
        if (Py.err_occurred()) Py.err_clear();
        decref(text); decref(type); decref(value); decref(trace);
    }
    int queued = Py.list_size(inst->messages) > 0;
    decref(result); decref(step); decref(time);
    Py.release(gil);
    if (queued && P.GetReal) {   /* pythonfmu delivers what the step logged, as it always does */
        fmi2ValueReference none = 0;
        fmi2Real nothing = 0.0;
        P.GetReal(inst->inner, &none, 0, &nothing);
    }
    if (done < 0) {
        say(&inst->host, inst->name, fmi2Error, "fmi2DoStep: the model raised a Python exception: %s", why);
        return fmi2Error;
    }
    return done ? fmi2OK : fmi2Discard;
}

/* ---- the resource location: FMI 2.0 gives a URI --------------------------------------------------- */
static int hex(int ch)
{
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1;
}

/* file:/abs, file:///abs, file://localhost/abs (RFC 8089), percent-decoded; a plain absolute
 * path is taken as it is.  0 and a reason in *why if it is none of these. */
static int resource_path(const char *uri, char *out, size_t cap, Text *why)
{
    const char *p;
    int decode = 1;
    if (strncasecmp(uri, "file:", 5) == 0) {
        p = uri + 5;
        if (p[0] == '/' && p[1] == '/') {
            const char *host = p + 2, *end = strchr(host, '/');
            size_t n = end ? (size_t)(end - host) : strlen(host);
            if (!end) {
                text_add(why, "it has no path after the host");
                return 0;
            }
            if (n != 0 && !(n == 9 && strncasecmp(host, "localhost", 9) == 0)) {
                text_add(why, "it names the host '%.*s': only local files (file:///path, file:/path, "
                         "file://localhost/path) can be loaded", (int)n, host);
                return 0;
            }
            p = end;
        }
        if (p[0] != '/') {
            text_add(why, "it is not an absolute file URI");
            return 0;
        }
    } else if (uri[0] == '/') {
        p = uri;
        decode = 0;
    } else {
        text_add(why, "it is neither a file: URI nor an absolute path");
        return 0;
    }
    size_t n = 0;
    for (; *p && n + 1 < cap; p++) {
        if (decode && (*p == '?' || *p == '#')) break;
        if (decode && *p == '%') {
            int hi = hex((unsigned char)p[1]), lo = hi < 0 ? -1 : hex((unsigned char)p[2]);
            if (hi < 0 || lo < 0 || (hi == 0 && lo == 0)) {
                text_add(why, "it has an invalid percent-escape at '%.3s'", p);
                return 0;
            }
            out[n++] = (char)(hi * 16 + lo);
            p += 2;
        } else {
            out[n++] = *p;
        }
    }
    if (*p && !(decode && (*p == '?' || *p == '#'))) {
        text_add(why, "it is too long");
        return 0;
    }
    out[n] = '\0';
    while (n > 1 && out[n - 1] == '/') out[--n] = '\0';
    return 1;
}

/* ---- the FMI 2.0 functions ----------------------------------------------------------------------- */
static void free_instance(Instance *inst)
{
    if (!inst) return;
    logging_free(&inst->logging);
    free(inst->name);
    inst->magic = 0;
    free(inst);
}

static Instance *instance_of(fmi2Component c)
{
    Instance *inst = c;
    return inst && inst->magic == INSTANCE_MAGIC && inst->inner ? inst : NULL;
}

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                     fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn)
{
    const char *name = instanceName ? instanceName : "";
    Text why = {0};
    char resources[PATH_MAX] = "";
    if (!functions) return NULL; /* nowhere to report anything: FMI requires the callbacks */
    if (!instanceName || !instanceName[0]) {
        say(functions, name, fmi2Error, "fmi2Instantiate: the instance name is empty");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        say(functions, name, fmi2Error, "fmi2Instantiate: this FMU supports co-simulation only (fmuType %d asked)",
            (int)fmuType);
        return NULL;
    }
    if (fmuResourceLocation && fmuResourceLocation[0]) {
        if (!resource_path(fmuResourceLocation, resources, sizeof resources, &why)) {
            say(functions, name, fmi2Error, "fmi2Instantiate: the resource location '%s' cannot be used: %s",
                fmuResourceLocation, text_get(&why));
            text_free(&why);
            return NULL;
        }
    } else { /* no location given: the resources folder of the FMU this library is in */
        pthread_mutex_lock(&g_lock);
        find_binary_dir();
        snprintf(resources, sizeof resources, "%s/../../resources", g_binary_dir);
        pthread_mutex_unlock(&g_lock);
        char resolved[PATH_MAX];
        if (realpath(resources, resolved)) copy(resources, sizeof resources, resolved);
        say(functions, name, fmi2Warning, "fmi2Instantiate: no resource location given; using %s", resources);
    }
    if (!check_resources(resources, &why)) {
        say(functions, name, fmi2Error, "fmi2Instantiate: the resource location '%s' cannot be used: %s",
            fmuResourceLocation ? fmuResourceLocation : "", text_get(&why));
        text_free(&why);
        return NULL;
    }
    if (!ensure_config(resources, &why)) {
        say(functions, name, fmi2Fatal, "fmi2Instantiate: %s", text_get(&why));
        text_free(&why);
        return NULL;
    }
    if (!token_matches(fmuGUID, resources, "guid", &why)) {
        say(functions, name, fmi2Error, "fmi2Instantiate: %s", text_get(&why));
        text_free(&why);
        return NULL;
    }
    if (!ensure_ready(&why)) {
        say(functions, name, fmi2Fatal, "fmi2Instantiate: %s", text_get(&why));
        text_free(&why);
        return NULL;
    }
    Instance *inst = calloc(1, sizeof *inst);
    if (!inst || !(inst->name = strdup(name))) {
        free(inst);
        say(functions, name, fmi2Fatal, "fmi2Instantiate: out of memory");
        return NULL;
    }
    inst->magic = INSTANCE_MAGIC;
    inst->host = *functions;
    inst->mine = *functions;
    inst->mine.logger = forward_log;
    inst->mine.componentEnvironment = inst;
    inst->logging.on = loggingOn != fmi2False;
    adopt_thread();
    /* one at a time in the process, but never wait for the lock holding the GIL: the holder of the
     * lock may be waiting for the GIL */
    pthread_mutex_t *serial = g_gil_check && !g_gil_check() ? instantiate_lock() : NULL;
    if (serial) pthread_mutex_lock(serial);
    /* pythonfmu logs only when logging is on: always on, the loader filters (forward_log) */
    inst->inner = P.Instantiate(instanceName, fmuType, fmuGUID, resources, &inst->mine, visible, fmi2True);
    if (serial) pthread_mutex_unlock(serial);
    if (!inst->inner) {
        say(functions, name, fmi2Fatal, "fmi2Instantiate: the model's Python code did not start (resources %s); "
            "the message before this one has the Python error", resources);
        free_instance(inst);
        return NULL;
    }
    inst->logged = fmi2OK;
    refresh_fast(inst);
    return inst;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    Instance *inst = instance_of(c);
    if (!inst) return;
    adopt_thread();
    release_fast(inst);
    P.FreeInstance(inst->inner);
    free_instance(inst);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                                      const fmi2String categories[])
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    if (!logging_set(&inst->logging, loggingOn != fmi2False, nCategories, categories)) return fmi2Error;
    adopt_thread();
    return P.SetDebugLogging ? P.SetDebugLogging(inst->inner, fmi2True, 0, NULL) : fmi2OK;
}

static fmi2Status missing(Instance *inst, const char *function)
{
    say(&inst->host, inst->name, fmi2Error, "%s: not provided by pythonfmu's library", function);
    return fmi2Error;
}

#define FORWARD(name, params, args)                                                                \
    EXPORT fmi2Status fmi2##name params                                                            \
    {                                                                                              \
        Instance *inst = instance_of(c);                                                           \
        if (!inst) return fmi2Error;                                                               \
        if (!P.name) return missing(inst, "fmi2" #name);                                           \
        adopt_thread();                                                                            \
        return answered(inst, P.name args);                                                        \
    }

/* ---- FMI 2.0's co-simulation state machine (section 4.2.4) --------------------------------------
 * A call outside its states, or with arguments the standard rules out, is refused here with
 * fmi2Error and has no effect (the state stays); what pythonfmu answers moves the state. */
enum { INSTANTIATED, INITIALIZATION, STEP_COMPLETE, STEP_FAILED, TERMINATED, ERROR_STATE, FATAL_STATE, N_STATES };
static const char *const STATE_NAME[N_STATES] = {"instantiated", "initializationMode", "stepComplete",
                                                 "stepFailed", "terminated", "error", "fatal"};
#define IN(s) (1u << (s))
#define GETTER_STATES (IN(INITIALIZATION) | IN(STEP_COMPLETE) | IN(STEP_FAILED) | IN(TERMINATED) | IN(ERROR_STATE))
#define SETTER_STATES (IN(INSTANTIATED) | IN(INITIALIZATION) | IN(STEP_COMPLETE))
#define RESET_STATES (IN(N_STATES) - 1 - IN(FATAL_STATE))

static int in_state(Instance *inst, const char *call, unsigned states)
{
    if (states & IN(inst->state)) return 1;
    char names[256] = "";
    for (int s = 0; s < N_STATES; s++)
        if (states & IN(s)) snprintf(names + strlen(names), sizeof names - strlen(names), "%s%s", names[0] ? ", " : "",
                                     STATE_NAME[s]);
    say(&inst->host, inst->name, fmi2Error, "%s: not allowed in state %s (only in %s); the call had no effect",
        call, STATE_NAME[inst->state], names);
    return 0;
}

/* pythonfmu answered `status`: the state it leaves (`next` when the call succeeded).
 * A model that refuses a call logs an error and returns normally (fmus/fmisupport): a Python
 * exception would make pythonfmu release the model's objects (then only Fatal is honest), so
 * the call is answered fmi2Error here when the model logged one during it. */
static fmi2Status moved(Instance *inst, fmi2Status status, int next)
{
    if (inst->logged >= fmi2Error && status < fmi2Error) status = fmi2Error;
    inst->logged = fmi2OK;
    if (status == fmi2Error) inst->state = ERROR_STATE;
    else if (status == fmi2Fatal) inst->state = FATAL_STATE;
    else inst->state = next;
    return status;
}

/* pythonfmu answered `status` to a call the model description declares no capability for (the
 * derivatives, the status queries): its Error there means "not provided" and has no effect, so the
 * state stays unless the answer is Fatal. */
static fmi2Status answered(Instance *inst, fmi2Status status)
{
    inst->logged = fmi2OK;
    if (status == fmi2Fatal) inst->state = FATAL_STATE;
    return status;
}

/* the getter or setter (`phase` -1: a getter) of `type` can take these value references */
static int can_access(Instance *inst, const char *call, int type, int phase, const fmi2ValueReference vr[],
                      size_t nvr, const void *value)
{
    if (!in_state(inst, call, phase < 0 ? GETTER_STATES : SETTER_STATES)) return 0;
    if (nvr && (!vr || !value)) {
        say(&inst->host, inst->name, fmi2Error, "%s: %zu value references but a NULL array", call, nvr);
        return 0;
    }
    Text why = {0};
    int refused = refused_references(vr, nvr, type, phase, TYPE_NAME[type], &why);
    if (refused)
        say(&inst->host, inst->name, fmi2Error, "%s: %s; the call had no effect", call, text_get(&why));
    text_free(&why);
    return !refused;
}

static int can_get(Instance *inst, const char *call, int type, const fmi2ValueReference vr[], size_t nvr,
                   const void *value)
{
    return can_access(inst, call, type, -1, vr, nvr, value);
}

static int can_set(Instance *inst, const char *call, int type, const fmi2ValueReference vr[], size_t nvr,
                   const void *value)
{
    return can_access(inst, call, type, inst->state == STEP_COMPLETE, vr, nvr, value);
}

#define FORWARD_IN(name, call, params, args)                                                     \
    EXPORT fmi2Status fmi2##name params                                                                  \
    {                                                                                                    \
        Instance *inst = instance_of(c);                                                                 \
        if (!inst) return fmi2Error;                                                                     \
        if (!P.name) return missing(inst, "fmi2" #name);                                                 \
        if (!(call)) return fmi2Error;                                                                   \
        adopt_thread();                                                                                  \
        return moved(inst, P.name args, inst->state);                                                    \
    }
#define GETTER(name, kind, type)                                                                         \
    FORWARD_IN(name, can_get(inst, "fmi2" #name, kind, vr, nvr, value),                                \
               (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, type value[]),               \
               (inst->inner, vr, nvr, value))
#define SETTER(name, kind, type)                                                                         \
    FORWARD_IN(name, can_set(inst, "fmi2" #name, kind, vr, nvr, value),                   \
               (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const type value[]),         \
               (inst->inner, vr, nvr, value))
GETTER(GetInteger, T_INTEGER, fmi2Integer)
GETTER(GetBoolean, T_BOOLEAN, fmi2Boolean)
GETTER(GetString, T_STRING, fmi2String)
SETTER(SetInteger, T_INTEGER, fmi2Integer)
SETTER(SetBoolean, T_BOOLEAN, fmi2Boolean)
SETTER(SetString, T_STRING, fmi2String)

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                                      fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    if (!P.SetupExperiment) return missing(inst, "fmi2SetupExperiment");
    if (!in_state(inst, "fmi2SetupExperiment", IN(INSTANTIATED))) return fmi2Error;
    if (inst->setup_done) {
        say(&inst->host, inst->name, fmi2Error, "fmi2SetupExperiment: called a second time (once per instance, "
            "or after fmi2Reset); the call had no effect");
        return fmi2Error;
    }
    if (!isfinite(startTime) || (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime))) {
        say(&inst->host, inst->name, fmi2Error, "fmi2SetupExperiment: startTime = %.17g s, stopTime = %.17g s "
            "(defined: %d): expected a finite start time and, if defined, a finite stop time >= it", startTime,
            stopTime, (int)stopTimeDefined);
        return fmi2Error;
    }
    adopt_thread();
    fmi2Status status = P.SetupExperiment(inst->inner, toleranceDefined, tolerance, startTime, stopTimeDefined,
                                          stopTime);
    if (status == fmi2OK || status == fmi2Warning) {
        inst->setup_done = 1;
        inst->time = startTime;
    }
    return moved(inst, status, inst->state);
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    if (!P.EnterInitializationMode) return missing(inst, "fmi2EnterInitializationMode");
    if (!in_state(inst, "fmi2EnterInitializationMode", IN(INSTANTIATED))) return fmi2Error;
    adopt_thread();
    return moved(inst, P.EnterInitializationMode(inst->inner), INITIALIZATION);
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    if (!P.ExitInitializationMode) return missing(inst, "fmi2ExitInitializationMode");
    if (!in_state(inst, "fmi2ExitInitializationMode", IN(INITIALIZATION))) return fmi2Error;
    adopt_thread();
    return moved(inst, P.ExitInitializationMode(inst->inner), STEP_COMPLETE);
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c)
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    if (!P.Terminate) return missing(inst, "fmi2Terminate");
    if (!in_state(inst, "fmi2Terminate", IN(STEP_COMPLETE) | IN(STEP_FAILED))) return fmi2Error;
    adopt_thread();
    return moved(inst, P.Terminate(inst->inner), TERMINATED);
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                             fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    if (!P.DoStep) return missing(inst, "fmi2DoStep");
    if (!in_state(inst, "fmi2DoStep", IN(STEP_COMPLETE))) return fmi2Error;
    const double t = currentCommunicationPoint, h = communicationStepSize;
    if (!(isfinite(h) && h > 0)) {
        say(&inst->host, inst->name, fmi2Error, "fmi2DoStep: communicationStepSize = %.17g s: expected a positive, "
            "finite step; the call had no effect", h);
        return fmi2Error;
    }
    /* the host's time may be a counter times the step, the FMU's a sum: equal to round-off */
    const double scale = fabs(inst->time) > 1.0 ? fabs(inst->time) : 1.0;   /* no libm: not linked */
    if (!isfinite(t) || fabs(t - inst->time) > 1e-9 * scale) {
        say(&inst->host, inst->name, fmi2Error, "fmi2DoStep: currentCommunicationPoint = %.17g s, but the FMU is "
            "at t = %.17g s: each step starts where the last one ended (this FMU cannot skip or roll back "
            "time); the call had no effect", t, inst->time);
        return fmi2Error;
    }
    adopt_thread();
    fmi2Status status = inst->do_step ? fast_do_step(inst, t, h)
                                      : P.DoStep(inst->inner, t, h, noSetFMUStatePriorToCurrentPoint);
    if (status == fmi2OK || status == fmi2Warning) inst->time = t + h;
    return moved(inst, status, status == fmi2Discard ? STEP_FAILED : STEP_COMPLETE);
}

/* canGetAndSetFMUstate and canSerializeFMUstate are false: refused, whatever pythonfmu would do */
static fmi2Status no_fmu_state(fmi2Component c, const char *call)
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    say(&inst->host, inst->name, fmi2Error, "%s: not supported: this FMU cannot save and restore its state "
        "(canGetAndSetFMUstate = false)", call);
    return fmi2Error;
}
EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    (void)state;
    return no_fmu_state(c, "fmi2GetFMUstate");
}
EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state)
{
    (void)state;
    return no_fmu_state(c, "fmi2SetFMUstate");
}
EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    (void)state;
    return no_fmu_state(c, "fmi2FreeFMUstate");
}
EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size)
{
    (void)state, (void)size;
    return no_fmu_state(c, "fmi2SerializedFMUstateSize");
}
EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size)
{
    (void)state, (void)bytes, (void)size;
    return no_fmu_state(c, "fmi2SerializeFMUstate");
}
EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state)
{
    (void)bytes, (void)size, (void)state;
    return no_fmu_state(c, "fmi2DeSerializeFMUstate");
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c)
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    say(&inst->host, inst->name, fmi2Error, "fmi2CancelStep: no step to cancel (fmi2DoStep returns when the step "
        "is done)");
    return fmi2Error;
}

FORWARD(GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference vUnknown[], size_t nUnknown,
                                   const fmi2ValueReference vKnown[], size_t nKnown, const fmi2Real dvKnown[],
                                   fmi2Real dvUnknown[]),
        (inst->inner, vUnknown, nUnknown, vKnown, nKnown, dvKnown, dvUnknown))
FORWARD(SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                  const fmi2Integer order[], const fmi2Real value[]),
        (inst->inner, vr, nvr, order, value))
FORWARD(GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                   const fmi2Integer order[], fmi2Real value[]),
        (inst->inner, vr, nvr, order, value))
FORWARD(GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *value), (inst->inner, s, value))
/* the last successful time is the loader's (the fast doStep does not tell pythonfmu): the end of
   the last step done; the other kinds are pythonfmu's */
EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    if (s == fmi2LastSuccessfulTime && value) {
        *value = inst->time;
        return fmi2OK;
    }
    if (!P.GetRealStatus) return missing(inst, "fmi2GetRealStatus");
    adopt_thread();
    return answered(inst, P.GetRealStatus(inst->inner, s, value));
}
FORWARD(GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *value), (inst->inner, s, value))
/* fmi2Terminated is the loader's too: a step this project's models discard (a state that left
   the finite numbers) cannot be followed by another, so the slave asks to end the simulation */
EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    if (s == fmi2Terminated && value) {
        *value = inst->state == STEP_FAILED ? fmi2True : fmi2False;
        return fmi2OK;
    }
    if (!P.GetBooleanStatus) return missing(inst, "fmi2GetBooleanStatus");
    adopt_thread();
    return answered(inst, P.GetBooleanStatus(inst->inner, s, value));
}
FORWARD(GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *value), (inst->inner, s, value))

/* the fast path where it can (fast_set_real), else pythonfmu's */
EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    if (!can_set(inst, "fmi2SetReal", T_REAL, vr, nvr, value)) return fmi2Error;
    for (size_t i = 0; i < nvr; i++)
        if (!isfinite(value[i])) {
            say(&inst->host, inst->name, fmi2Error, "fmi2SetReal: %s = %g (value reference %u): expected a finite "
                "number; the call had no effect", name_of(vr[i]), value[i], vr[i]);
            return fmi2Error;
        }
    adopt_thread();
    if (inst->set_real && fast_set_real(inst, vr, nvr, value)) return fmi2OK;
    if (!P.SetReal) return missing(inst, "fmi2SetReal");
    return moved(inst, P.SetReal(inst->inner, vr, nvr, value), inst->state);
}

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    if (!can_get(inst, "fmi2GetReal", T_REAL, vr, nvr, value)) return fmi2Error;
    adopt_thread();
    fmi2Status status;
    if (inst->get_real && fast_get_real(inst, vr, nvr, value)) status = fmi2OK;
    else if (!P.GetReal) return missing(inst, "fmi2GetReal");
    else status = moved(inst, P.GetReal(inst->inner, vr, nvr, value), inst->state);
    if (status > fmi2Warning) return status;
    /* finite inputs and parameters can still overflow a model (an input of 1e308 times a gain):
       an infinity or NaN is never answered with OK, the instance cannot go on */
    for (size_t i = 0; i < nvr; i++)
        if (!isfinite(value[i])) {
            say(&inst->host, inst->name, fmi2Error, "fmi2GetReal: %s = %g (value reference %u) is not finite: an "
                "input or parameter is out of the model's range; the instance is in state %s (fmi2Reset to go on)",
                name_of(vr[i]), value[i], vr[i], STATE_NAME[ERROR_STATE]);
            return moved(inst, fmi2Error, inst->state);
        }
    return status;
}

/* pythonfmu makes a new Python slave: the fast path follows it */
EXPORT fmi2Status fmi2Reset(fmi2Component c)
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    if (!P.Reset) return missing(inst, "fmi2Reset");
    if (!in_state(inst, "fmi2Reset", RESET_STATES)) return fmi2Error;
    adopt_thread();
    release_fast(inst);
    fmi2Status status = P.Reset(inst->inner);
    refresh_fast(inst);
    inst->setup_done = 0;
    inst->time = 0.0;
    return moved(inst, status, INSTANTIATED);
}
