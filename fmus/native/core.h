/*
 * What the FMI 2.0 and FMI 3.0 fronts of the teleop FMU loader share (loader.c, loader3.c): each
 * includes this file once and is compiled into binaries/<platform>/<modelIdentifier>.so of an
 * FMU, with pythonfmu's (or pythonfmu3's) own library moved beside it.
 *
 *   - the configuration written at install (teleop-fmu-loader.cfg): the FMU's GUID or
 *     instantiation token, the Python it was built with, the variables by value reference with
 *     their names and types, and which of them can be set before and after initialisation;
 *   - the resource location as a plain, checked path;
 *   - Python: the interpreter of the process if there is one, else a libpython loaded and
 *     initialised isolated from the host's environment, the GIL released (pythonfmu takes it on
 *     every call); pythonfmu's library loaded, its functions resolved by the front
 *     (resolve_functions);
 *   - threads: a Python thread state kept per host thread (adopt_thread) and one instantiation
 *     at a time in the process, whatever FMU (instantiate_lock).
 *
 * A front defines BINARY_FOLDER (the platform folder of its FMI version) and resolve_functions
 * before including this file.
 */

#define _GNU_SOURCE
#include <ctype.h>
#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <math.h>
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

/* ---- the host's debug logging (loggingOn, SetDebugLogging's categories) ------------------------ */
typedef struct {
    int on;
    size_t n;            /* 0: every category */
    char **names;
} Logging;

static void logging_free(Logging *l)
{
    for (size_t i = 0; i < l->n; i++) free(l->names[i]);
    free(l->names);
    l->names = NULL, l->n = 0;
}

/* 0 (and `l` unchanged) when out of memory */
static int logging_set(Logging *l, int on, size_t n, const char *const names[])
{
    char **copies = NULL;
    if (!on || !names) n = 0;
    if (n && !(copies = calloc(n, sizeof *copies))) return 0;
    for (size_t i = 0; i < n; i++)
        if (!(copies[i] = strdup(names[i] ? names[i] : ""))) {
            for (size_t j = 0; j < i; j++) free(copies[j]);
            free(copies);
            return 0;
        }
    logging_free(l);
    l->on = on, l->n = n, l->names = copies;
    return 1;
}

/* a message of `category` that is no warning or error is passed on only when this is true */
static int logging_wants(const Logging *l, const char *category)
{
    if (!l->on) return 0;
    if (l->n == 0) return 1;
    for (size_t i = 0; i < l->n; i++)
        if (strcmp(l->names[i], "logAll") == 0 || (category && strcmp(l->names[i], category) == 0)) return 1;
    return 0;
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

/* The variables by type and value reference (config lines variables_<type>), and those that can
 * be set (FMI 2.0 section 3.2.3, FMI 3.0 section 2.2.5): before and in initialisation
 * (parameters and inputs) and in step mode (inputs and tunable parameters), from the lines
 * settable_init_<type> and settable_step_<type>; sorted value references.  FMI 3.0's Float64
 * and Int32 are the real and integer lists (the models declare no other numeric type). */
enum { T_REAL, T_INTEGER, T_BOOLEAN, T_STRING, N_TYPES };
static const char *const TYPE_NAME[N_TYPES] = {"real", "integer", "boolean", "string"};
typedef struct {
    size_t n;
    unsigned *vr;
} VrList;
static VrList g_variables[N_TYPES];
static VrList g_settable[2][N_TYPES];   /* [0]: instantiated and initialization mode, [1]: step mode */

static void parse_list(VrList *list, const char *value)
{
    free(list->vr);
    list->n = 0;
    list->vr = malloc((strlen(value) / 2 + 1) * sizeof *list->vr);
    for (const char *p = value; list->vr && *p;) {
        char *end;
        unsigned long v = strtoul(p, &end, 10);
        if (end == p) break;
        list->vr[list->n++] = (unsigned)v;
        p = end + strspn(end, " ,");
    }
}

static void parse_lists(const char *key, const char *value)
{
    char name[64];
    for (int type = 0; type < N_TYPES; type++) {
        snprintf(name, sizeof name, "variables_%s", TYPE_NAME[type]);
        if (strcmp(key, name) == 0) parse_list(&g_variables[type], value);
        for (int phase = 0; phase < 2; phase++) {
            snprintf(name, sizeof name, "settable_%s_%s", phase ? "step" : "init", TYPE_NAME[type]);
            if (strcmp(key, name) == 0) parse_list(&g_settable[phase][type], value);
        }
    }
}

static int listed(const VrList *list, unsigned vr)
{
    size_t lo = 0, hi = list->n;
    while (lo < hi) {
        size_t mid = (lo + hi) / 2;
        if (list->vr[mid] == vr) return 1;
        if (list->vr[mid] < vr) lo = mid + 1;
        else hi = mid;
    }
    return 0;
}

/* the variables' names by value reference (config lines name.<vr>=<name>), for messages */
static char **g_names;
static size_t g_n_names;

static void parse_name(const char *key, const char *value)
{
    char *end;
    unsigned long vr = strtoul(key + 5, &end, 10);
    if (end == key + 5 || *end || vr > 1000000) return;
    if (vr >= g_n_names) {
        char **more = realloc(g_names, (vr + 1) * sizeof *more);
        if (!more) return;
        memset(more + g_n_names, 0, (vr + 1 - g_n_names) * sizeof *more);
        g_names = more;
        g_n_names = vr + 1;
    }
    free(g_names[vr]);
    g_names[vr] = strdup(value);
}

static const char *name_of(unsigned vr)
{
    return vr < g_n_names && g_names[vr] ? g_names[vr] : "?";
}

/* the type of the variable with this value reference, or -1 when there is none */
static int type_of(unsigned vr)
{
    for (int type = 0; type < N_TYPES; type++)
        if (listed(&g_variables[type], vr)) return type;
    return -1;
}

/* Why a getter or setter of `type` cannot take these value references (written into *why), or 0
 * when it can: pythonfmu would answer an unknown one, or one of another type, with a Python
 * exception, which releases the model (Fatal).  `phase`: -1 a getter, else the setter's phase
 * (0: instantiated or initialising, 1: step mode). */
static int refused_references(const unsigned vr[], size_t nvr, int type, int phase, const char *type_name,
                              Text *why)
{
    for (size_t i = 0; i < nvr; i++) {
        int actual = type_of(vr[i]);
        if (actual < 0) {
            text_add(why, "no variable has value reference %u", vr[i]);
            return 1;
        }
        if (actual != type) {
            text_add(why, "%s (value reference %u) is not a%s %s variable", name_of(vr[i]), vr[i],
                     strchr("aeiouAEIOU", type_name[0]) ? "n" : "", type_name);
            return 1;
        }
        if (phase >= 0 && !listed(&g_settable[phase][type], vr[i])) {
            text_add(why, "%s (value reference %u) cannot be set %s", name_of(vr[i]), vr[i],
                     phase ? "after initialization (only inputs and tunable parameters can)"
                           : "(only parameters and inputs can be set, not outputs)");
            return 1;
        }
    }
    return 0;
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
        if (strncmp(key, "settable_", 9) == 0 || strncmp(key, "variables_", 10) == 0) parse_lists(key, value);
        if (strncmp(key, "name.", 5) == 0) parse_name(key, value);
    }
    fclose(f);
    return c->pythonfmu_library[0] != '\0';
}

/* ---- the resources folder ------------------------------------------------------------------- */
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

/* The attribute `name` (guid, instantiationToken) of <fmiModelDescription ...> in the file, or 0 */
static int model_description_attribute(const char *path, const char *name, char *out, size_t cap)
{
    FILE *f = fopen(path, "rb");
    if (!f) return 0;
    char head[65536];
    size_t n = fread(head, 1, sizeof head - 1, f), len = strlen(name);
    fclose(f);
    head[n] = '\0';
    char *tag = strstr(head, "<fmiModelDescription");
    if (!tag) return 0;
    char *end = strchr(tag, '>');
    if (!end) return 0;
    *end = '\0';
    for (char *p = tag + strlen("<fmiModelDescription"); (p = strstr(p, name)) != NULL; p += len) {
        if (!isspace((unsigned char)p[-1])) continue;
        char *q = p + len;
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

/* 0 and why, unless `given` (the host's GUID or instantiation token) is this FMU's (recorded at
 * install) and the resources are this FMU's (the model description next to them, if any, says
 * the same) */
static int token_matches(const char *given, const char *resources, const char *attribute, Text *why)
{
    char found[256] = "", md[PATH_MAX + 32];
    if (!given || strcmp(given, g_config.guid) != 0) {
        text_add(why, "the %s given by the host, '%s', does not match this FMU's, '%s': the host read the "
                 "modelDescription.xml of another FMU, or of an older build of this one", attribute, given ? given : "(null)",
                 g_config.guid);
        return 0;
    }
    snprintf(md, sizeof md, "%s/../modelDescription.xml", resources);
    if (model_description_attribute(md, attribute, found, sizeof found) && strcmp(found, given) != 0) {
        text_add(why, "the resources '%s' belong to another FMU (%s '%s' in %s; this FMU's is '%s')", resources,
                 attribute, found, md, given);
        return 0;
    }
    return 1;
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
            snprintf(other, sizeof other, "%s/../binaries/" BINARY_FOLDER "/%s", resources, CONFIG_NAME);
            have_config = read_config(other, &g_config);
            if (have_config) snprintf(g_binary_dir, sizeof g_binary_dir, "%s/../binaries/" BINARY_FOLDER, resources);
        }
        if (!have_config)
            text_add(err, "the loader's configuration %s is missing or unreadable: this FMU is damaged; rebuild "
                     "it (make fmus, or python -m fmus.native.install FMU)", path);
    }
    pthread_mutex_unlock(&g_lock);
    return have_config;
}

/* defined by the front: pythonfmu's functions taken from its library; 0 and why if it is not one */
static int resolve_functions(void *library, const char *path, Text *err);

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
    if (!resolve_functions(g_library, path, err)) {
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
