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
 * Build: cc -shared -fPIC -fvisibility=hidden -Wl,-Bsymbolic -Wl,-z,defs [-DTELEOP_WITH_PYTHON_H
 * -I<include dir of the Python the FMUs are built with>] loader.c -ldl -lpthread
 * (python -m fmus.native.install does it).  With Python.h the loader initialises a libpython
 * of the same major.minor through PyConfig; any other version (only when TELEOP_FMU_LIBPYTHON
 * asks for it) through the older, version-independent API.  No Python function is linked:
 * all of them are looked up at run time.
 */
#define _GNU_SOURCE
#include <ctype.h>
#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>
#include <wchar.h>

#ifdef TELEOP_WITH_PYTHON_H
#define PY_SSIZE_T_CLEAN
#include <Python.h> /* PyConfig, PyPreConfig and PyStatus only: no function of it is linked */
#endif

#define EXPORT __attribute__((visibility("default")))
#define LOADER_MAGIC_TEXT "TELEOP_FMU_LOADER 1"
#define CONFIG_NAME "teleop-fmu-loader.cfg"
#define ENV_LIBPYTHON "TELEOP_FMU_LIBPYTHON"
#define ENV_HOME "TELEOP_FMU_PYTHONHOME"
#define INSTANCE_MAGIC 0x7e1e0f30u

/* install.py recognises an installed loader by this string */
EXPORT const char teleop_fmu_loader_id[] = LOADER_MAGIC_TEXT;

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
    int debug_logging;            /* the host's loggingOn / fmi2SetDebugLogging */
    size_t n_categories;
    char **categories;
    char *name;
    void *set_real, *get_real, *messages;   /* the model's, for the fast path (see take_fast); NULL: none */
} Instance;

/* ---- small helpers ---------------------------------------------------------------------------- */
typedef struct {
    char *s;
    size_t n, cap;
} Text;

static void text_add(Text *t, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void text_add(Text *t, const char *fmt, ...)
{
    va_list ap;
    for (;;) {
        size_t room = t->cap - t->n;
        va_start(ap, fmt);
        int k = t->s ? vsnprintf(t->s + t->n, room, fmt, ap) : -1;
        va_end(ap);
        if (k >= 0 && (size_t)k < room) {
            t->n += (size_t)k;
            return;
        }
        size_t cap = (t->cap ? t->cap * 2 : 512) + (k > 0 ? (size_t)k : 0);
        char *s = realloc(t->s, cap);
        if (!s) return;
        if (!t->s) s[0] = '\0';
        t->s = s;
        t->cap = cap;
    }
}

static const char *text_get(const Text *t) { return t->s ? t->s : ""; }
static void text_free(Text *t)
{
    free(t->s);
    t->s = NULL;
    t->n = t->cap = 0;
}

static int is_file(const char *path)
{
    struct stat st;
    return path && path[0] && stat(path, &st) == 0 && S_ISREG(st.st_mode);
}

static int is_dir(const char *path)
{
    struct stat st;
    return path && path[0] && stat(path, &st) == 0 && S_ISDIR(st.st_mode);
}

static void copy(char *dst, size_t cap, const char *src)
{
    snprintf(dst, cap, "%s", src ? src : "");
}

static void dirname_of(char *path)
{
    char *slash = strrchr(path, '/');
    if (slash == path) path[1] = '\0';
    else if (slash) *slash = '\0';
    else copy(path, 2, ".");
}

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
    if (!wanted && inst->debug_logging) {
        wanted = inst->n_categories == 0;
        for (size_t i = 0; !wanted && i < inst->n_categories; i++)
            wanted = strcmp(inst->categories[i], "logAll") == 0 ||
                     (category && strcmp(inst->categories[i], category) == 0);
    }
    if (wanted) deliver(&inst->host, instance, status, category, message);
}

/* ---- where this library is, and its configuration ---------------------------------------------- */
typedef struct {
    char guid[256];
    char model_identifier[256];
    char pythonfmu_library[256];
    char python_version[32];      /* major.minor the FMU was built with */
    char python_version_full[64];
    char libpython[PATH_MAX];
    char libpython_soname[256];
    char home[PATH_MAX];
    char executable[PATH_MAX];
} Config;

static pthread_mutex_t g_lock = PTHREAD_MUTEX_INITIALIZER;
static int g_ready;                  /* Python usable and pythonfmu's library loaded */
static char g_broken[4096];          /* a failure that cannot be retried (interpreter touched) */
static void *g_library;              /* pythonfmu's library */
static Config g_config;
static char g_binary_dir[PATH_MAX];  /* folder of this library, from dladdr */
static void (*g_release_pythonfmu_state)(void);
static void release_pythonfmu_state(void) { g_release_pythonfmu_state(); }
static int (*g_gil_check)(void);     /* PyGILState_Check */
static __thread int t_adopted;       /* see adopt_thread */
static void *(*g_this_thread_state)(void);
static int (*g_gil_ensure)(void);
static void *(*g_save_thread)(void);

static void anchor(void) { }

static void find_binary_dir(void)
{
    Dl_info info;
    if (g_binary_dir[0]) return;
    if (dladdr((void *)&anchor, &info) && info.dli_fname && strchr(info.dli_fname, '/')) {
        char resolved[PATH_MAX];
        copy(g_binary_dir, sizeof g_binary_dir, realpath(info.dli_fname, resolved) ? resolved : info.dli_fname);
        dirname_of(g_binary_dir);
    }
}

static void strip(char *s)
{
    size_t n = strlen(s);
    while (n && (s[n - 1] == '\n' || s[n - 1] == '\r')) s[--n] = '\0';
}

static int read_config(const char *path, Config *c)
{
    FILE *f = fopen(path, "r");
    if (!f) return 0;
    char line[PATH_MAX + 64];
    memset(c, 0, sizeof *c);
    while (fgets(line, sizeof line, f)) {
        strip(line);
        char *eq = strchr(line, '=');
        if (line[0] == '#' || !eq) continue;
        *eq = '\0';
        const char *key = line, *value = eq + 1;
#define KEY(field)                                                                                 \
    if (strcmp(key, #field) == 0) copy(c->field, sizeof c->field, value);
        KEY(guid) KEY(model_identifier) KEY(pythonfmu_library) KEY(python_version)
        KEY(python_version_full) KEY(libpython) KEY(libpython_soname) KEY(home) KEY(executable)
#undef KEY
    }
    fclose(f);
    return c->pythonfmu_library[0] != '\0';
}

/* ---- the resource location ------------------------------------------------------------------- */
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

/* the folder pythonfmu will read: it must hold slavemodule.txt and the script it names */
static int check_resources(const char *dir, Text *why)
{
    char path[PATH_MAX + 300], module[256] = "";
    if (!is_dir(dir)) {
        text_add(why, "'%s' is not a folder", dir);
        return 0;
    }
    /* pythonfmu 0.7.0 turns "%20" into a space and cuts at "file://" in the path it is given */
    if (strstr(dir, "%20") || strstr(dir, "file://")) {
        text_add(why, "'%s' contains \"%%20\" or \"file://\", which pythonfmu would rewrite: unpack the FMU "
                 "into another folder", dir);
        return 0;
    }
    snprintf(path, sizeof path, "%s/slavemodule.txt", dir);
    FILE *f = fopen(path, "r");
    if (!f || !fgets(module, sizeof module, f)) {
        if (f) fclose(f);
        text_add(why, "'%s' cannot be read: this is not the resources folder of a pythonfmu FMU", path);
        return 0;
    }
    fclose(f);
    strip(module);
    snprintf(path, sizeof path, "%s/%s.py", dir, module);
    if (!module[0] || !is_file(path)) {
        text_add(why, "the model script '%s' named in slavemodule.txt is missing", path);
        return 0;
    }
    return 1;
}

/* the guid attribute of <fmiModelDescription ...> in the file, or 0 */
static int model_description_guid(const char *path, char *out, size_t cap)
{
    FILE *f = fopen(path, "rb");
    if (!f) return 0;
    char head[65536];
    size_t n = fread(head, 1, sizeof head - 1, f);
    fclose(f);
    head[n] = '\0';
    char *tag = strstr(head, "<fmiModelDescription");
    if (!tag) return 0;
    char *end = strchr(tag, '>');
    if (!end) return 0;
    *end = '\0';
    for (char *p = tag + strlen("<fmiModelDescription"); (p = strstr(p, "guid")) != NULL; p += 4) {
        if (!isspace((unsigned char)p[-1])) continue;
        char *q = p + 4;
        while (isspace((unsigned char)*q)) q++;
        if (*q++ != '=') continue;
        while (isspace((unsigned char)*q)) q++;
        char quote = *q++;
        if (quote != '"' && quote != '\'') continue;
        char *close = strchr(q, quote);
        if (!close) return 0;
        snprintf(out, cap, "%.*s", (int)(close - q), q);
        return 1;
    }
    return 0;
}

/* ---- Python -------------------------------------------------------------------------------------- */
typedef int (*IsInitializedFn)(void);
typedef const char *(*GetVersionFn)(void);
typedef void *(*SaveThreadFn)(void);

static void *py_symbol(void *handle, const char *name)
{
    return handle ? dlsym(handle, name) : dlsym(RTLD_DEFAULT, name);
}

/* "3.11" of "3.11.7 (main, ...)" */
static void major_minor(const char *version, char *out, size_t cap)
{
    int major = 0, minor = 0;
    if (version && sscanf(version, "%d.%d", &major, &minor) == 2) snprintf(out, cap, "%d.%d", major, minor);
    else copy(out, cap, "?");
}

static int has_stdlib(const char *home, const char *version)
{
    char path[PATH_MAX + 64];
    for (int i = 0; i < 2; i++) {
        snprintf(path, sizeof path, "%s/%s/python%s/os.py", home, i ? "lib64" : "lib", version);
        if (is_file(path)) return 1;
    }
    return 0;
}

static void built_with(Text *t)
{
    const Config *c = &g_config;
    text_add(t, "The FMU was built with Python %s (libpython %s, home %s).",
             c->python_version_full[0] ? c->python_version_full : c->python_version,
             c->libpython[0] ? c->libpython : "(not recorded: that Python has no shared libpython)",
             c->home[0] ? c->home : "?");
}

/* the file a dlopen handle of a libpython came from (the name given may be a bare soname) */
static void *opened(void *h, const char *name, char *path, size_t cap)
{
    Dl_info info;
    void *sym = dlsym(h, "Py_GetVersion");
    copy(path, cap, sym && dladdr(sym, &info) && info.dli_fname && info.dli_fname[0] ? info.dli_fname : name);
    return h;
}

/* dlopen a libpython: TELEOP_FMU_LIBPYTHON, the recorded one, then the usual places */
static void *open_libpython(char *path, size_t cap, Text *err)
{
    const Config *c = &g_config;
    const char *forced = getenv(ENV_LIBPYTHON);
    void *h;
    if (forced && forced[0]) {
        h = dlopen(forced, RTLD_NOW | RTLD_GLOBAL);
        if (h) return opened(h, forced, path, cap);
        text_add(err, "%s=%s cannot be loaded: %s. ", ENV_LIBPYTHON, forced, dlerror());
        built_with(err);
        text_add(err, " Fix: set %s to the path of a shared libpython (libpython%s.so.1.0 of a Python %s "
                 "built with --enable-shared), or unset it.", ENV_LIBPYTHON, c->python_version, c->python_version);
        return NULL;
    }
    Text tried = {0};
    char candidate[PATH_MAX + 64];
    const char *names[2] = {c->libpython_soname[0] ? c->libpython_soname : NULL, NULL};
    char fallback[64];
    snprintf(fallback, sizeof fallback, "libpython%s.so", c->python_version);
    names[1] = fallback;
    static const char *dirs[] = {
        "/usr/local/lib",
#if defined(__x86_64__)
        "/usr/lib/x86_64-linux-gnu",
#elif defined(__aarch64__)
        "/usr/lib/aarch64-linux-gnu",
#endif
        "/usr/lib64", "/usr/lib",
    };
    if (c->libpython[0]) {
        if (is_file(c->libpython) && (h = dlopen(c->libpython, RTLD_NOW | RTLD_GLOBAL)) != NULL) {
            copy(path, cap, c->libpython);
            text_free(&tried);
            return h;
        }
        text_add(&tried, "%s (recorded at build time: %s)", c->libpython,
                 is_file(c->libpython) ? dlerror() : "no such file");
    }
    for (int i = 0; i < 2; i++) {
        if (!names[i] || !c->python_version[0]) continue;
        if ((h = dlopen(names[i], RTLD_NOW | RTLD_GLOBAL)) != NULL) {
            text_free(&tried);
            return opened(h, names[i], path, cap);
        }
        text_add(&tried, "%s%s (library search path)", tried.n ? ", " : "", names[i]);
        for (size_t d = 0; d < sizeof dirs / sizeof dirs[0]; d++) {
            snprintf(candidate, sizeof candidate, "%s/%s", dirs[d], names[i]);
            if (is_file(candidate) && (h = dlopen(candidate, RTLD_NOW | RTLD_GLOBAL)) != NULL) {
                copy(path, cap, candidate);
                text_free(&tried);
                return h;
            }
        }
        text_add(&tried, ", %s in %s and the other usual folders", names[i], dirs[0]);
    }
    text_add(err, "no Python %s runtime found: this process has no Python interpreter and no shared "
             "libpython%s could be loaded (tried: %s). ", c->python_version, c->python_version, text_get(&tried));
    built_with(err);
    text_add(err, " Fix: install Python %s with a shared libpython, or set %s to the path of one "
             "(e.g. %s=/path/to/libpython%s.so.1.0), and %s to its prefix if its standard library is "
             "not in <prefix>/lib/python%s.", c->python_version, ENV_LIBPYTHON, ENV_LIBPYTHON,
             c->python_version, ENV_HOME, c->python_version);
    text_free(&tried);
    return NULL;
}

/* The home (prefix) for the libpython at `lib` of version `version` (major.minor). */
static int choose_home(const char *lib, const char *version, char *home, size_t cap, Text *err)
{
    const Config *c = &g_config;
    const char *forced = getenv(ENV_HOME);
    if (forced && forced[0]) {
        if (has_stdlib(forced, version)) {
            copy(home, cap, forced);
            return 1;
        }
        text_add(err, "%s=%s has no standard library of Python %s (no lib/python%s/os.py in it). Fix: set "
                 "%s to the prefix of the Python whose libpython is %s, or unset it.",
                 ENV_HOME, forced, version, version, ENV_HOME, lib);
        return 0;
    }
    char real_lib[PATH_MAX] = "", real_recorded[PATH_MAX] = "";
    int same_lib = c->libpython[0] && realpath(lib, real_lib) && realpath(c->libpython, real_recorded) &&
                   strcmp(real_lib, real_recorded) == 0;
    if (same_lib && has_stdlib(c->home, version)) {
        copy(home, cap, c->home);
        return 1;
    }
    /* the prefix the library lives under: <prefix>/lib[/<multiarch>]/libpythonX.Y.so */
    char up[PATH_MAX];
    copy(up, sizeof up, real_lib[0] ? real_lib : lib);
    for (int level = 0; level < 3 && strcmp(up, "/") != 0; level++) {
        dirname_of(up);
        if (has_stdlib(up, version)) {
            copy(home, cap, up);
            return 1;
        }
    }
    if (strcmp(version, c->python_version) == 0 && has_stdlib(c->home, version)) {
        copy(home, cap, c->home);
        return 1;
    }
    text_add(err, "the standard library of Python %s for %s is not found (no lib/python%s/os.py next to it, "
             "nor in %s). ", version, lib, version, c->home[0] ? c->home : "the recorded home");
    built_with(err);
    text_add(err, " Fix: set %s to the prefix of that Python (the folder that holds lib/python%s).", ENV_HOME,
             version);
    return 0;
}

#ifdef TELEOP_WITH_PYTHON_H
static int status_failed(PyStatus status, const char *step, Text *err)
{
    if (status._type == 0) return 0;
    text_add(err, "Python initialisation failed at %s: %s%s%s", step, status.func ? status.func : "",
             status.func ? ": " : "", status.err_msg ? status.err_msg : "exit requested");
    return 1;
}

/* The interpreter of the same major.minor as the headers: an isolated PyConfig with a home. */
static int initialise_with_config(void *h, const char *home, const char *executable, Text *err)
{
    PyStatus (*pre_initialize)(const PyPreConfig *) = py_symbol(h, "Py_PreInitialize");
    void (*pre_init_isolated)(PyPreConfig *) = py_symbol(h, "PyPreConfig_InitIsolatedConfig");
    void (*init_isolated)(PyConfig *) = py_symbol(h, "PyConfig_InitIsolatedConfig");
    PyStatus (*set_string)(PyConfig *, wchar_t **, const char *) = py_symbol(h, "PyConfig_SetBytesString");
    PyStatus (*initialize)(const PyConfig *) = py_symbol(h, "Py_InitializeFromConfig");
    void (*clear)(PyConfig *) = py_symbol(h, "PyConfig_Clear");
    if (!pre_initialize || !pre_init_isolated || !init_isolated || !set_string || !initialize || !clear) {
        text_add(err, "this libpython lacks the PyConfig API");
        return 0;
    }
    PyPreConfig pre;
    pre_init_isolated(&pre);
    pre.utf8_mode = 1; /* paths and files in UTF-8 whatever the host's locale */
    if (status_failed(pre_initialize(&pre), "Py_PreInitialize", err)) return 0;
    PyConfig config;
    init_isolated(&config);        /* no environment variables, no user site, no signal handlers */
    config.buffered_stdio = 0;     /* the interpreter is not finalised: nothing may wait in a buffer */
    config.write_bytecode = 0;     /* the unpacked FMU may be read-only */
    int failed = status_failed(set_string(&config, &config.home, home), "PyConfig home", err);
    if (!failed && executable && is_file(executable))
        failed = status_failed(set_string(&config, &config.executable, executable), "PyConfig executable", err);
    if (!failed) failed = status_failed(initialize(&config), "Py_InitializeFromConfig", err);
    clear(&config);
    return !failed;
}
#endif

/* Any other version: the API that did not change (deprecated since 3.11, present up to 3.13). */
static int initialise_legacy(void *h, const char *home, const char *executable, Text *err)
{
    static wchar_t *home_w, *program_w; /* Py_SetPythonHome and Py_SetProgramName keep the pointers */
    wchar_t *(*decode)(const char *, size_t *) = py_symbol(h, "Py_DecodeLocale");
    void (*set_home)(const wchar_t *) = py_symbol(h, "Py_SetPythonHome");
    void (*set_program)(const wchar_t *) = py_symbol(h, "Py_SetProgramName");
    void (*initialize)(int) = py_symbol(h, "Py_InitializeEx");
    if (!decode || !set_home || !initialize) {
        text_add(err, "this libpython lacks Py_SetPythonHome/Py_InitializeEx: use a Python of the version the "
                 "FMU was built with");
        return 0;
    }
    static const char *flags[] = {"Py_IsolatedFlag", "Py_IgnoreEnvironmentFlag", "Py_NoUserSiteDirectory",
                                  "Py_DontWriteBytecodeFlag", "Py_UnbufferedStdioFlag", "Py_UTF8Mode"};
    for (size_t i = 0; i < sizeof flags / sizeof flags[0]; i++) {
        int *flag = py_symbol(h, flags[i]);
        if (flag) *flag = 1;
    }
    home_w = decode(home, NULL);
    if (!home_w) {
        text_add(err, "cannot decode the home path %s", home);
        return 0;
    }
    set_home(home_w);
    if (set_program && executable && (program_w = decode(executable, NULL)) != NULL)
        set_program(program_w); /* a path: it becomes sys.executable */
    initialize(0); /* 0: no signal handlers in the host */
    return 1;
}

/* Python initialised, the GIL released.  0 and *err when not; *touched when the interpreter may
 * be half-initialised (no second attempt). */
static int start_python(void *h, const char *lib, int *touched, Text *err)
{
    GetVersionFn get_version = py_symbol(h, "Py_GetVersion");
    IsInitializedFn is_initialized = py_symbol(h, "Py_IsInitialized");
    SaveThreadFn save_thread = py_symbol(h, "PyEval_SaveThread");
    if (!get_version || !is_initialized || !save_thread) {
        text_add(err, "%s is not a usable libpython (Py_GetVersion, Py_IsInitialized or PyEval_SaveThread "
                 "missing)", lib);
        return 0;
    }
    /* several copies of this loader (one per FMU) may start at once: a lock on the library file
     * is one lock for all of them.  Taken before Py_GetVersion, which fills a static buffer on
     * its first call: read while another copy's initialisation writes it, it once gave no
     * version at all (tests/test_native_hosts.py, five FMUs from five threads) */
    int fd = open(lib, O_RDONLY | O_CLOEXEC);
    if (fd >= 0) flock(fd, LOCK_EX);
    char version[32], home[PATH_MAX];
    major_minor(get_version(), version, sizeof version);
    int ok = choose_home(lib, version, home, sizeof home, err);
    if (ok && !is_initialized()) {
        /* sys.executable: the recorded one for the recorded home, else <home>/bin/pythonX.Y */
        char executable[PATH_MAX + 64] = "";
        if (strcmp(version, g_config.python_version) == 0 && strcmp(home, g_config.home) == 0 &&
            is_file(g_config.executable))
            copy(executable, sizeof executable, g_config.executable);
        else {
            snprintf(executable, sizeof executable, "%s/bin/python%s", home, version);
            if (!is_file(executable)) executable[0] = '\0';
        }
        *touched = 1;
#ifdef TELEOP_WITH_PYTHON_H
        char headers[32];
        snprintf(headers, sizeof headers, "%d.%d", PY_MAJOR_VERSION, PY_MINOR_VERSION);
        if (strcmp(version, headers) == 0)
            ok = initialise_with_config(h, home, executable[0] ? executable : NULL, err);
        else
#endif
            ok = initialise_legacy(h, home, executable[0] ? executable : NULL, err);
        if (ok && is_initialized()) save_thread(); /* pythonfmu takes the GIL with PyGILState_Ensure */
        else if (ok) {
            text_add(err, "Python %s at %s did not initialise (home %s)", version, lib, home);
            ok = 0;
        }
    }
    if (fd >= 0) {
        flock(fd, LOCK_UN);
        close(fd);
    }
    return ok;
}

/* The loader's configuration (next to this library, else found from the resources folder). */
static int ensure_config(const char *resources, Text *err)
{
    static int have_config;
    pthread_mutex_lock(&g_lock);
    if (!have_config) {
        find_binary_dir();
        char path[PATH_MAX + 300];
        snprintf(path, sizeof path, "%s/%s", g_binary_dir, CONFIG_NAME);
        have_config = g_binary_dir[0] && read_config(path, &g_config);
        if (!have_config && resources) { /* a host that copied this library elsewhere */
            char other[PATH_MAX + 300];
            snprintf(other, sizeof other, "%s/../binaries/linux64/%s", resources, CONFIG_NAME);
            have_config = read_config(other, &g_config);
            if (have_config) snprintf(g_binary_dir, sizeof g_binary_dir, "%s/../binaries/linux64", resources);
        }
        if (!have_config)
            text_add(err, "the loader's configuration %s is missing or unreadable: this FMU is damaged; rebuild "
                     "it (make fmus, or python -m fmus.native.install FMU)", path);
    }
    pthread_mutex_unlock(&g_lock);
    return have_config;
}

/* Python usable and pythonfmu's library loaded; else 0 and the reason */
static int ensure_ready(Text *err)
{
    pthread_mutex_lock(&g_lock);
    if (g_ready) {
        pthread_mutex_unlock(&g_lock);
        return 1;
    }
    if (g_broken[0]) {
        text_add(err, "%s", g_broken);
        pthread_mutex_unlock(&g_lock);
        return 0;
    }
    IsInitializedFn is_initialized = (IsInitializedFn)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (!is_initialized || !is_initialized()) {
        void *h = NULL;
        char lib[PATH_MAX] = "";
        if (is_initialized) { /* a libpython in the process, not initialised */
            Dl_info info;
            if (dladdr((void *)is_initialized, &info) && info.dli_fname) copy(lib, sizeof lib, info.dli_fname);
        } else if ((h = open_libpython(lib, sizeof lib, err)) == NULL) {
            pthread_mutex_unlock(&g_lock);
            return 0;
        }
        int touched = 0;
        if (!start_python(h, lib, &touched, err)) {
            if (touched) copy(g_broken, sizeof g_broken, text_get(err));
            pthread_mutex_unlock(&g_lock);
            return 0;
        }
    }
    char path[PATH_MAX + 300];
    snprintf(path, sizeof path, "%s/%s", g_binary_dir, g_config.pythonfmu_library);
    g_library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!g_library) {
        text_add(err, "pythonfmu's library cannot be loaded: %s", dlerror());
        pthread_mutex_unlock(&g_lock);
        return 0;
    }
#define RESOLVE(ret, name, args) *(void **)&P.name = dlsym(g_library, "fmi2" #name);
    FMI2_FUNCTIONS(RESOLVE)
#undef RESOLVE
    if (!P.Instantiate || !P.FreeInstance) {
        text_add(err, "%s is not an FMI 2.0 library (no fmi2Instantiate/fmi2FreeInstance)", path);
        dlclose(g_library);
        g_library = NULL;
        pthread_mutex_unlock(&g_lock);
        return 0;
    }
    /* pythonfmu 0.7.0 releases its static PyState twice at exit: once by the shared_ptr's static
     * destructor (an atexit handler), then by its ELF destructor, which assigns to the destroyed
     * shared_ptr (valgrind: invalid read in finalizePythonInterpreter).  Releasing it ourselves
     * from an atexit handler registered now, after its static constructors, runs first and leaves
     * both with an empty pointer.  It holds no Python object (the interpreter is not its own) and
     * it is made again by the next fmi2Instantiate, so running at our unload is harmless too. */
    *(void **)&g_release_pythonfmu_state = dlsym(g_library, "finalizePythonInterpreter");
    if (g_release_pythonfmu_state) atexit(release_pythonfmu_state);
    *(void **)&g_this_thread_state = dlsym(RTLD_DEFAULT, "PyGILState_GetThisThreadState");
    *(void **)&g_gil_ensure = dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    *(void **)&g_save_thread = dlsym(RTLD_DEFAULT, "PyEval_SaveThread");
    *(void **)&g_gil_check = dlsym(RTLD_DEFAULT, "PyGILState_Check");
    g_ready = 1;
    pthread_mutex_unlock(&g_lock);
    return 1;
}

/* pythonfmu's fmi2Instantiate is not safe against another one running at the same time in the
 * same interpreter: its findClass and the FMU scripts' imports share sys.modules (measured: five
 * FMUs instantiated at once from five threads fail with KeyError or crash with SIGSEGV).  All
 * copies of this loader in a process serialise it on one mutex, found through the interpreter
 * they share: sys._teleop_fmu_instantiate_lock holds its address (made once, never freed). */
#define LOCK_ATTRIBUTE "_teleop_fmu_instantiate_lock"
static pthread_mutex_t *g_instantiate_lock;

static pthread_mutex_t *instantiate_lock(void)
{
    pthread_mutex_t *m = __atomic_load_n(&g_instantiate_lock, __ATOMIC_ACQUIRE);
    if (m) return m;
    int (*ensure)(void) = dlsym(RTLD_DEFAULT, "PyGILState_Ensure");
    void (*release)(int) = dlsym(RTLD_DEFAULT, "PyGILState_Release");
    void *(*get)(const char *) = dlsym(RTLD_DEFAULT, "PySys_GetObject");
    int (*set)(const char *, void *) = dlsym(RTLD_DEFAULT, "PySys_SetObject");
    void *(*from_pointer)(void *) = dlsym(RTLD_DEFAULT, "PyLong_FromVoidPtr");
    void *(*as_pointer)(void *) = dlsym(RTLD_DEFAULT, "PyLong_AsVoidPtr");
    void (*decref)(void *) = dlsym(RTLD_DEFAULT, "Py_DecRef");
    void (*clear)(void) = dlsym(RTLD_DEFAULT, "PyErr_Clear");
    if (!ensure || !release || !get || !set || !from_pointer || !as_pointer || !decref || !clear) return NULL;
    int gil = ensure();
    void *held = get(LOCK_ATTRIBUTE); /* borrowed; NULL without an exception when absent */
    if (held && !(m = as_pointer(held))) clear();
    if (!m && (m = malloc(sizeof *m)) != NULL) {
        pthread_mutex_init(m, NULL);
        void *value = from_pointer(m);
        if (!value || set(LOCK_ATTRIBUTE, value) != 0) clear();
        if (value) decref(value);
    }
    release(gil);
    __atomic_store_n(&g_instantiate_lock, m, __ATOMIC_RELEASE);
    return m;
}

/* pythonfmu wraps every call in PyGILState_Ensure/Release.  On a thread without a Python thread
 * state that creates and destroys one per call (an allocation, an mmap of its frame stack); a
 * host thread gets one on its first call instead, kept (the GIL released) for the thread's
 * life.  Threads that have one (Python threads, the thread that initialised Python) are left
 * alone. */

static void adopt_thread(void)
{
    if (t_adopted) return;
    t_adopted = 1;
    if (g_this_thread_state && g_gil_ensure && g_save_thread && g_this_thread_state() == NULL) {
        g_gil_ensure();
        g_save_thread();
    }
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
 * message waiting in the log queue (which pythonfmu's repeated call delivers).  fmi2DoStep,
 * fmi2Reset (a new Python slave: the fast path is taken again) and the rest stay pythonfmu's. */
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
    PY(none, "_Py_NoneStruct");
#undef PY
    int ok = Py.ensure && Py.release && Py.sys_get && Py.sys_set && Py.weak_get && Py.get_attr && Py.utf8 &&
             Py.tuple_new && Py.tuple_set && Py.long_from && Py.float_from && Py.float_as && Py.call &&
             Py.list_size && Py.list_get && Py.err_occurred && Py.err_clear && Py.decref && Py.none;
    Py.ready = ok ? 1 : -1;
    return ok;
}

static void decref(void *o) { if (o) Py.decref(o); }

static void drop_fast(Instance *inst)
{
    decref(inst->set_real); decref(inst->get_real); decref(inst->messages);
    inst->set_real = inst->get_real = inst->messages = NULL;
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
        inst->messages = Py.get_attr(slave, "log_queue");
        if (!inst->set_real || !inst->get_real || !inst->messages || Py.list_size(inst->messages) < 0)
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
    if (!inst->set_real && !inst->get_real && !inst->messages) return;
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

/* ---- the FMI 2.0 functions ----------------------------------------------------------------------- */
static void free_instance(Instance *inst)
{
    if (!inst) return;
    for (size_t i = 0; i < inst->n_categories; i++) free(inst->categories[i]);
    free(inst->categories);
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
    char expected[256] = "", md[PATH_MAX + 32];
    snprintf(md, sizeof md, "%s/../modelDescription.xml", resources);
    const char *source = md;
    if (!model_description_guid(md, expected, sizeof expected)) {
        copy(expected, sizeof expected, g_config.guid);
        source = "the GUID recorded when the loader was installed";
    }
    if (!fmuGUID || strcmp(fmuGUID, expected) != 0) {
        say(functions, name, fmi2Error,
            "fmi2Instantiate: the GUID given by the host, '%s', does not match this FMU's GUID '%s' (%s): the "
            "host read the model description of another FMU, or of an older build of this one",
            fmuGUID ? fmuGUID : "(null)", expected, source);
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
    inst->debug_logging = loggingOn != fmi2False;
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
    char **copies = NULL;
    size_t n = loggingOn && categories ? nCategories : 0;
    if (n && !(copies = calloc(n, sizeof *copies))) return fmi2Error;
    for (size_t i = 0; i < n; i++)
        if (!(copies[i] = strdup(categories[i] ? categories[i] : ""))) {
            for (size_t j = 0; j < i; j++) free(copies[j]);
            free(copies);
            return fmi2Error;
        }
    for (size_t i = 0; i < inst->n_categories; i++) free(inst->categories[i]);
    free(inst->categories);
    inst->categories = copies;
    inst->n_categories = n;
    inst->debug_logging = loggingOn != fmi2False;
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
        return P.name args;                                                                        \
    }

FORWARD(SetupExperiment, (fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance, fmi2Real startTime,
                          fmi2Boolean stopTimeDefined, fmi2Real stopTime),
        (inst->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime))
FORWARD(EnterInitializationMode, (fmi2Component c), (inst->inner))
FORWARD(ExitInitializationMode, (fmi2Component c), (inst->inner))
FORWARD(Terminate, (fmi2Component c), (inst->inner))
FORWARD(GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]),
        (inst->inner, vr, nvr, value))
FORWARD(GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]),
        (inst->inner, vr, nvr, value))
FORWARD(GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]),
        (inst->inner, vr, nvr, value))
FORWARD(SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]),
        (inst->inner, vr, nvr, value))
FORWARD(SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]),
        (inst->inner, vr, nvr, value))
FORWARD(SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]),
        (inst->inner, vr, nvr, value))
FORWARD(GetFMUstate, (fmi2Component c, fmi2FMUstate *state), (inst->inner, state))
FORWARD(SetFMUstate, (fmi2Component c, fmi2FMUstate state), (inst->inner, state))
FORWARD(FreeFMUstate, (fmi2Component c, fmi2FMUstate *state), (inst->inner, state))
FORWARD(SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate state, size_t *size), (inst->inner, state, size))
FORWARD(SerializeFMUstate, (fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size),
        (inst->inner, state, bytes, size))
FORWARD(DeSerializeFMUstate, (fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state),
        (inst->inner, bytes, size, state))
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
FORWARD(DoStep, (fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                 fmi2Boolean noSetFMUStatePriorToCurrentPoint),
        (inst->inner, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint))
FORWARD(CancelStep, (fmi2Component c), (inst->inner))
FORWARD(GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *value), (inst->inner, s, value))
FORWARD(GetRealStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Real *value), (inst->inner, s, value))
FORWARD(GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *value), (inst->inner, s, value))
FORWARD(GetBooleanStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value), (inst->inner, s, value))
FORWARD(GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *value), (inst->inner, s, value))

/* the fast path where it can (fast_set_real), else pythonfmu's */
EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    adopt_thread();
    if (inst->set_real && (nvr == 0 || (vr && value)) && fast_set_real(inst, vr, nvr, value)) return fmi2OK;
    return P.SetReal ? P.SetReal(inst->inner, vr, nvr, value) : missing(inst, "fmi2SetReal");
}

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    adopt_thread();
    if (inst->get_real && (nvr == 0 || (vr && value)) && fast_get_real(inst, vr, nvr, value)) return fmi2OK;
    return P.GetReal ? P.GetReal(inst->inner, vr, nvr, value) : missing(inst, "fmi2GetReal");
}

/* pythonfmu makes a new Python slave: the fast path follows it */
EXPORT fmi2Status fmi2Reset(fmi2Component c)
{
    Instance *inst = instance_of(c);
    if (!inst) return fmi2Error;
    if (!P.Reset) return missing(inst, "fmi2Reset");
    adopt_thread();
    release_fast(inst);
    fmi2Status status = P.Reset(inst->inner);
    refresh_fast(inst);
    return status;
}
