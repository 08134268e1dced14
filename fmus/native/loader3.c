/*
 * teleop FMU loader, FMI 3.0 front: binaries/x86_64-linux/<modelIdentifier>.so of every FMI 3.0
 * FMU built by this project, in front of pythonfmu3's library (moved beside it, name in
 * teleop-fmu-loader.cfg).  What it shares with the FMI 2.0 front (loader.c) is in core.h:
 * Python started where the host has none, the configuration, the resource path, threads.
 *
 * pythonfmu3 0.3.4 alone crashes its host on much that FMI 3.0 allows a host to try: a resource
 * path that is not a readable resources folder (SIGSEGV), a NULL logger with logging on
 * (SIGABRT), any function it does not implement (a C++ exception through a C function:
 * SIGABRT), any call after a Python exception (it releases the model's Python objects and keeps
 * the pointers: SIGSEGV), instantiations from several threads at once (SIGSEGV); it accepts any
 * instantiation token, any call in any state, and answers fmi3DoStep without writing its output
 * arguments.  This front answers all of that itself, before pythonfmu3 sees a call:
 *   - fmi3InstantiateCoSimulation: a non-empty instance name, this FMU's instantiation token
 *     and resources (token_matches), a resource path that is an absolute path of a folder that
 *     holds the model (check_resources), no event mode; one instantiation at a time in the
 *     process (instantiate_lock), the model's messages always collected (forward_log) and passed
 *     on as the host's logging settings ask, never to a NULL logger;
 *   - FMI 3.0's co-simulation state machine (section 4.2.1, without event mode): a call outside
 *     the states it is allowed in is answered fmi3Error with a message naming the call, the
 *     state and the states it needs, and has no effect;
 *   - fmi3EnterInitializationMode from t = 0 only (pythonfmu3 drops startTime: the models start
 *     at 0), with a finite stop time not before it; fmi3DoStep with a positive, finite step from
 *     the FMU's time, its output arguments written;
 *   - getters and setters: every value reference a variable of the function's type (Float64,
 *     Int32, Boolean, String; the models have no other), settable now when set, one value per
 *     scalar, finite Float64 values in, and a non-finite Float64 out answered fmi3Error;
 *   - everything the models do not have (FMU state, clocks, Binary, the other numeric types,
 *     model exchange and scheduled execution, derivatives, configuration and event mode):
 *     fmi3Error with a message, without reaching pythonfmu3;
 *   - a call during which the model logged an error is answered fmi3Error (the models refuse
 *     with a message, never with an exception: fmus/fmisupport); after fmi3Fatal only
 *     fmi3FreeInstance, which then releases only this front's part (pythonfmu3's objects are
 *     already gone: releasing them again would crash).
 *
 * Build: cc -shared -fPIC -fvisibility=hidden -Wl,-Bsymbolic -Wl,-z,defs [-DTELEOP_WITH_PYTHON_H
 * -I<include dir of the Python the FMUs are built with>] loader3.c -ldl -lpthread
 * (python -m fmus.native.install does it).
 */
#define BINARY_FOLDER "x86_64-linux"
#include "core.h"

#include <stdbool.h>
#include <stdint.h>

/* ---- FMI 3.0 types (fmi3PlatformTypes.h, fmi3FunctionTypes.h), written for this file ---- */
typedef void *fmi3Instance;
typedef void *fmi3InstanceEnvironment;
typedef void *fmi3FMUState;
typedef uint32_t fmi3ValueReference;
typedef float fmi3Float32;
typedef double fmi3Float64;
typedef int8_t fmi3Int8;
typedef uint8_t fmi3UInt8;
typedef int16_t fmi3Int16;
typedef uint16_t fmi3UInt16;
typedef int32_t fmi3Int32;
typedef uint32_t fmi3UInt32;
typedef int64_t fmi3Int64;
typedef uint64_t fmi3UInt64;
typedef bool fmi3Boolean;
typedef char fmi3Char;
typedef const fmi3Char *fmi3String;
typedef uint8_t fmi3Byte;
typedef const fmi3Byte *fmi3Binary;
typedef bool fmi3Clock;
typedef enum { fmi3OK, fmi3Warning, fmi3Discard, fmi3Error, fmi3Fatal } fmi3Status;
typedef int fmi3DependencyKind;
typedef int fmi3IntervalQualifier;

typedef void (*fmi3LogMessageCallback)(fmi3InstanceEnvironment, fmi3Status, fmi3String, fmi3String);
typedef void (*fmi3IntermediateUpdateCallback)(fmi3InstanceEnvironment, fmi3Float64, fmi3Boolean, fmi3Boolean,
                                               fmi3Boolean, fmi3Boolean, fmi3Boolean *, fmi3Float64 *);

/* ---- the functions of pythonfmu3's library this front forwards to ------------------------------ */
#define FMI3_FUNCTIONS(X)                                                                            \
    X(fmi3Instance, InstantiateCoSimulation,                                                         \
      (fmi3String, fmi3String, fmi3String, fmi3Boolean, fmi3Boolean, fmi3Boolean, fmi3Boolean,       \
       const fmi3ValueReference[], size_t, fmi3InstanceEnvironment, fmi3LogMessageCallback,          \
       fmi3IntermediateUpdateCallback))                                                              \
    X(void, FreeInstance, (fmi3Instance))                                                            \
    X(fmi3Status, EnterInitializationMode,                                                           \
      (fmi3Instance, fmi3Boolean, fmi3Float64, fmi3Float64, fmi3Boolean, fmi3Float64))               \
    X(fmi3Status, ExitInitializationMode, (fmi3Instance))                                            \
    X(fmi3Status, Terminate, (fmi3Instance))                                                         \
    X(fmi3Status, Reset, (fmi3Instance))                                                             \
    X(fmi3Status, GetFloat64, (fmi3Instance, const fmi3ValueReference[], size_t, fmi3Float64[], size_t)) \
    X(fmi3Status, GetInt32, (fmi3Instance, const fmi3ValueReference[], size_t, fmi3Int32[], size_t)) \
    X(fmi3Status, GetBoolean, (fmi3Instance, const fmi3ValueReference[], size_t, fmi3Boolean[], size_t)) \
    X(fmi3Status, GetString, (fmi3Instance, const fmi3ValueReference[], size_t, fmi3String[], size_t)) \
    X(fmi3Status, SetFloat64,                                                                        \
      (fmi3Instance, const fmi3ValueReference[], size_t, const fmi3Float64[], size_t))               \
    X(fmi3Status, SetInt32, (fmi3Instance, const fmi3ValueReference[], size_t, const fmi3Int32[], size_t)) \
    X(fmi3Status, SetBoolean,                                                                        \
      (fmi3Instance, const fmi3ValueReference[], size_t, const fmi3Boolean[], size_t))               \
    X(fmi3Status, SetString, (fmi3Instance, const fmi3ValueReference[], size_t, const fmi3String[], size_t)) \
    X(fmi3Status, DoStep,                                                                            \
      (fmi3Instance, fmi3Float64, fmi3Float64, fmi3Boolean, fmi3Boolean *, fmi3Boolean *, fmi3Boolean *, \
       fmi3Float64 *))

#define DECLARE_POINTER(ret, name, args) ret(*name) args;
static struct {
    FMI3_FUNCTIONS(DECLARE_POINTER)
} P;
#undef DECLARE_POINTER

static int resolve_functions(void *library, const char *path, Text *err)
{
#define RESOLVE(ret, name, args) *(void **)&P.name = dlsym(library, "fmi3" #name);
    FMI3_FUNCTIONS(RESOLVE)
#undef RESOLVE
#define PRESENT(ret, name, args) &&P.name
    if (!(1 FMI3_FUNCTIONS(PRESENT))) {
        text_add(err, "%s is not pythonfmu3's FMI 3.0 library (a co-simulation function is missing)", path);
        return 0;
    }
#undef PRESENT
    return 1;
}

/* ---- one instance ------------------------------------------------------------------------------ */
enum { INSTANTIATED, INITIALIZATION, STEP_MODE, TERMINATED, ERROR_STATE, FATAL_STATE, N_STATES };
static const char *const STATE_NAME[N_STATES] = {"Instantiated", "Initialization Mode", "Step Mode", "Terminated",
                                                 "an error state", "a fatal state"};
#define IN(s) (1u << (s))
#define GETTER_STATES (IN(INITIALIZATION) | IN(STEP_MODE) | IN(TERMINATED) | IN(ERROR_STATE))
#define SETTER_STATES (IN(INSTANTIATED) | IN(INITIALIZATION) | IN(STEP_MODE))

typedef struct {
    unsigned magic;
    fmi3Instance inner;
    fmi3InstanceEnvironment environment;   /* the host's */
    fmi3LogMessageCallback logger;         /* the host's; may be NULL */
    Logging logging;                       /* loggingOn / fmi3SetDebugLogging */
    char *name;
    int state;
    double time;     /* the FMU's time: 0, then the end of the last step */
    int logged;      /* the worst status the model logged in the current call (see moved) */
} Instance;

static void deliver(fmi3LogMessageCallback logger, fmi3InstanceEnvironment environment, fmi3Status status,
                    const char *category, const char *message)
{
    if (logger) logger(environment, status, category, message);
}

static const char *category_of(fmi3Status status)
{
    switch (status) {
    case fmi3Warning: return "logStatusWarning";
    case fmi3Discard: return "logStatusDiscard";
    case fmi3Error: return "logStatusError";
    case fmi3Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

/* a message of the front, prefixed with the instance name (FMI 3.0's logger has no argument for it) */
static void say_to(fmi3LogMessageCallback logger, fmi3InstanceEnvironment environment, const char *name,
                   fmi3Status status, const char *fmt, ...) __attribute__((format(printf, 5, 6)));
static void say_to(fmi3LogMessageCallback logger, fmi3InstanceEnvironment environment, const char *name,
                   fmi3Status status, const char *fmt, ...)
{
    char buffer[8192];
    int n = snprintf(buffer, sizeof buffer, "%s: ", name && name[0] ? name : "(no instance name)");
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buffer + n, sizeof buffer - (size_t)n, fmt, ap);
    va_end(ap);
    deliver(logger, environment, status, category_of(status), buffer);
}
#define say(inst, status, ...) say_to((inst)->logger, (inst)->environment, (inst)->name, status, __VA_ARGS__)

/* pythonfmu3 calls this with every message of the model (its logging is always on) */
static void forward_log(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    Instance *inst = env;
    if (!inst || !message) return;
    if ((int)status > inst->logged) inst->logged = status;
    int wanted = status != fmi3OK;
    if (!wanted) wanted = logging_wants(&inst->logging, category);
    if (wanted) deliver(inst->logger, inst->environment, status, category && category[0] ? category
                                                                              : category_of(status), message);
}

static void free_instance(Instance *inst)
{
    logging_free(&inst->logging);
    free(inst->name);
    inst->magic = 0;
    free(inst);
}

static Instance *instance_of(fmi3Instance c)
{
    Instance *inst = c;
    return inst && inst->magic == INSTANCE_MAGIC && inst->inner ? inst : NULL;
}

static int in_state(Instance *inst, const char *call, unsigned states)
{
    if (states & IN(inst->state)) return 1;
    char names[256] = "";
    for (int s = 0; s < N_STATES; s++)
        if (states & IN(s))
            snprintf(names + strlen(names), sizeof names - strlen(names), "%s%s", names[0] ? ", " : "",
                     STATE_NAME[s]);
    say(inst, fmi3Error, "%s: not allowed in %s (only in %s); the call had no effect", call,
        STATE_NAME[inst->state], names);
    return 0;
}

/* pythonfmu3 answered `status`: the state it leaves (`next` when the call succeeded); a call in
 * which the model logged an error is an error (see the comment at the top) */
static fmi3Status moved(Instance *inst, fmi3Status status, int next)
{
    if (inst->logged >= fmi3Error && status < fmi3Error) status = fmi3Error;
    inst->logged = fmi3OK;
    inst->state = status == fmi3Error ? ERROR_STATE : status == fmi3Fatal ? FATAL_STATE : next;
    return status;
}

#define INSTANCE_OR_ERROR(c)                                                                         \
    Instance *inst = instance_of(c);                                                                 \
    if (!inst) return fmi3Error

/* ---- instantiation and the life cycle -------------------------------------------------------------- */
EXPORT const char *fmi3GetVersion(void) { return "3.0"; }

EXPORT fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                                fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                                fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                                const fmi3ValueReference requiredIntermediateVariables[],
                                                size_t nRequiredIntermediateVariables,
                                                fmi3InstanceEnvironment instanceEnvironment,
                                                fmi3LogMessageCallback logMessage,
                                                fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)earlyReturnAllowed, (void)requiredIntermediateVariables, (void)intermediateUpdate;
    const char *name = instanceName ? instanceName : "";
    Text why = {0};
    char resources[PATH_MAX] = "";
#define REFUSE(status, ...)                                                                           \
    do {                                                                                              \
        say_to(logMessage, instanceEnvironment, name, status, __VA_ARGS__);                           \
        text_free(&why);                                                                              \
        return NULL;                                                                                  \
    } while (0)
    if (!name[0]) REFUSE(fmi3Error, "fmi3InstantiateCoSimulation: the instance name is empty");
    if (eventModeUsed) REFUSE(fmi3Error, "fmi3InstantiateCoSimulation: eventModeUsed = true, but this FMU has no event mode");
    if (nRequiredIntermediateVariables)
        REFUSE(fmi3Error, "fmi3InstantiateCoSimulation: %zu required intermediate variables, but this FMU provides "
               "no intermediate update", nRequiredIntermediateVariables);
    if (resourcePath && resourcePath[0]) {
        if (resourcePath[0] != '/')
            REFUSE(fmi3Error, "fmi3InstantiateCoSimulation: resourcePath '%s' is not an absolute path (FMI 3.0 "
                   "gives the resources folder as a path, not a URI)", resourcePath);
        if (strlen(resourcePath) >= sizeof resources)
            REFUSE(fmi3Error, "fmi3InstantiateCoSimulation: resourcePath is %zu bytes long, longer than a path "
                   "can be here (%zu)", strlen(resourcePath), sizeof resources - 1);
        copy(resources, sizeof resources, resourcePath);
        for (size_t n = strlen(resources); n > 1 && resources[n - 1] == '/'; n--) resources[n - 1] = '\0';
    } else { /* none given: the resources folder of the FMU this library is in */
        pthread_mutex_lock(&g_lock);
        find_binary_dir();
        snprintf(resources, sizeof resources, "%s/../../resources", g_binary_dir);
        pthread_mutex_unlock(&g_lock);
        char resolved[PATH_MAX];
        if (realpath(resources, resolved)) copy(resources, sizeof resources, resolved);
        say_to(logMessage, instanceEnvironment, name, fmi3Warning,
               "fmi3InstantiateCoSimulation: no resourcePath given; using %s", resources);
    }
    if (!check_resources(resources, &why))
        REFUSE(fmi3Error, "fmi3InstantiateCoSimulation: resourcePath '%s' cannot be used: %s",
               resourcePath ? resourcePath : "", text_get(&why));
    if (!ensure_config(resources, &why)) REFUSE(fmi3Fatal, "fmi3InstantiateCoSimulation: %s", text_get(&why));
    if (!token_matches(instantiationToken, resources, "instantiationToken", &why))
        REFUSE(fmi3Error, "fmi3InstantiateCoSimulation: %s", text_get(&why));
    if (!ensure_ready(&why)) REFUSE(fmi3Fatal, "fmi3InstantiateCoSimulation: %s", text_get(&why));
    Instance *inst = calloc(1, sizeof *inst);
    if (!inst || !(inst->name = strdup(name))) {
        free(inst);
        REFUSE(fmi3Fatal, "fmi3InstantiateCoSimulation: out of memory");
    }
#undef REFUSE
    inst->magic = INSTANCE_MAGIC;
    inst->environment = instanceEnvironment;
    inst->logger = logMessage;
    inst->logging.on = loggingOn;
    char location[PATH_MAX + 1];
    snprintf(location, sizeof location, "%s/", resources);   /* FMI 3.0: with the trailing separator */
    adopt_thread();
    /* one at a time in the process, but never wait for the lock holding the GIL (see loader.c) */
    pthread_mutex_t *serial = g_gil_check && !g_gil_check() ? instantiate_lock() : NULL;
    if (serial) pthread_mutex_lock(serial);
    inst->inner = P.InstantiateCoSimulation(instanceName, instantiationToken, location, visible, true, false, false,
                                            NULL, 0, inst, forward_log, NULL);
    if (serial) pthread_mutex_unlock(serial);
    if (!inst->inner) {
        say_to(logMessage, instanceEnvironment, name, fmi3Fatal, "fmi3InstantiateCoSimulation: the model's Python "
               "code did not start (resources %s); the message before this one has the Python error", resources);
        free_instance(inst);
        return NULL;
    }
    inst->logged = fmi3OK;
    return inst;
}

EXPORT void fmi3FreeInstance(fmi3Instance c)
{
    Instance *inst = instance_of(c);
    if (!inst) return;
    adopt_thread();
    if (inst->state != FATAL_STATE) P.FreeInstance(inst->inner);
    free_instance(inst);
}

EXPORT fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean loggingOn, size_t nCategories,
                                      const fmi3String categories[])
{
    INSTANCE_OR_ERROR(c);
    return logging_set(&inst->logging, loggingOn, nCategories, categories) ? fmi3OK : fmi3Error;
}

EXPORT fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                              fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    INSTANCE_OR_ERROR(c);
    if (!in_state(inst, "fmi3EnterInitializationMode", IN(INSTANTIATED))) return fmi3Error;
    if (startTime != 0.0) {
        say(inst, fmi3Error, "fmi3EnterInitializationMode: startTime = %.17g s: the FMI 3.0 builds start at t = 0 only "
            "(pythonfmu3 0.3.4 does not pass startTime to the model); the call had no effect", startTime);
        return fmi3Error;
    }
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime)) {
        say(inst, fmi3Error, "fmi3EnterInitializationMode: stopTime = %.17g s: expected a finite time >= startTime "
            "= %.17g s; the call had no effect", stopTime, startTime);
        return fmi3Error;
    }
    adopt_thread();
    inst->time = startTime;
    return moved(inst, P.EnterInitializationMode(inst->inner, toleranceDefined, tolerance, startTime, stopTimeDefined,
                                                 stopTime), INITIALIZATION);
}

EXPORT fmi3Status fmi3ExitInitializationMode(fmi3Instance c)
{
    INSTANCE_OR_ERROR(c);
    if (!in_state(inst, "fmi3ExitInitializationMode", IN(INITIALIZATION))) return fmi3Error;
    adopt_thread();
    return moved(inst, P.ExitInitializationMode(inst->inner), STEP_MODE);
}

EXPORT fmi3Status fmi3Terminate(fmi3Instance c)
{
    INSTANCE_OR_ERROR(c);
    if (!in_state(inst, "fmi3Terminate", IN(STEP_MODE))) return fmi3Error;
    adopt_thread();
    return moved(inst, P.Terminate(inst->inner), TERMINATED);
}

EXPORT fmi3Status fmi3Reset(fmi3Instance c)
{
    INSTANCE_OR_ERROR(c);
    if (!in_state(inst, "fmi3Reset", IN(N_STATES) - 1 - IN(FATAL_STATE))) return fmi3Error;
    adopt_thread();
    inst->time = 0.0;
    return moved(inst, P.Reset(inst->inner), INSTANTIATED);
}

EXPORT fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                             fmi3Boolean noSetFMUStatePriorToCurrentCommunicationPoint,
                             fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                             fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    INSTANCE_OR_ERROR(c);
    if (!in_state(inst, "fmi3DoStep", IN(STEP_MODE))) return fmi3Error;
    const double t = currentCommunicationPoint, h = communicationStepSize;
    if (!eventHandlingNeeded || !terminateSimulation || !earlyReturn || !lastSuccessfulTime) {
        say(inst, fmi3Error, "fmi3DoStep: an output argument (eventHandlingNeeded, terminateSimulation, earlyReturn, "
            "lastSuccessfulTime) is NULL; the call had no effect");
        return fmi3Error;
    }
    if (!(isfinite(h) && h > 0)) {
        say(inst, fmi3Error, "fmi3DoStep: communicationStepSize = %.17g s: expected a positive, finite step; the call "
            "had no effect", h);
        return fmi3Error;
    }
    if (!isfinite(t) || fabs(t - inst->time) > 1e-9 * (fabs(inst->time) > 1 ? fabs(inst->time) : 1)) {
        say(inst, fmi3Error, "fmi3DoStep: currentCommunicationPoint = %.17g s, but the FMU is at t = %.17g s: each "
            "step starts where the last one ended (this FMU cannot skip or roll back time); the call had no effect",
            t, inst->time);
        return fmi3Error;
    }
    adopt_thread();
    fmi3Boolean event = false, terminate = false, early = false;
    double reached = t;
    fmi3Status status = moved(inst, P.DoStep(inst->inner, t, h, noSetFMUStatePriorToCurrentCommunicationPoint, &event,
                                             &terminate, &early, &reached), STEP_MODE);
    if (status <= fmi3Warning) inst->time = t + h;
    *eventHandlingNeeded = false;
    *terminateSimulation = false;
    *earlyReturn = false;
    *lastSuccessfulTime = inst->time;
    return status;
}

/* ---- getters and setters ----------------------------------------------------------------------- */
/* the getter or setter (`phase` -1: a getter) can take these value references and values */
static int can_access(Instance *inst, const char *call, int type, int phase, const fmi3ValueReference vr[],
                      size_t nvr, const void *values, size_t nValues, const char *type_name)
{
    if (!in_state(inst, call, phase < 0 ? GETTER_STATES : SETTER_STATES)) return 0;
    if (nvr && (!vr || !values)) {
        say(inst, fmi3Error, "%s: %zu value references but a NULL array; the call had no effect", call, nvr);
        return 0;
    }
    if (nValues != nvr) {
        say(inst, fmi3Error, "%s: nValues = %zu for %zu value references (every variable of this FMU is a scalar); "
            "the call had no effect", call, nValues, nvr);
        return 0;
    }
    Text why = {0};
    int refused = refused_references(vr, nvr, type, phase, type_name, &why);
    if (refused) say(inst, fmi3Error, "%s: %s; the call had no effect", call, text_get(&why));
    text_free(&why);
    return !refused;
}

static int setter_phase(const Instance *inst) { return inst->state == STEP_MODE; }

EXPORT fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                                 size_t nValues)
{
    INSTANCE_OR_ERROR(c);
    if (!can_access(inst, "fmi3GetFloat64", T_REAL, -1, vr, nvr, values, nValues, "Float64")) return fmi3Error;
    adopt_thread();
    fmi3Status status = moved(inst, P.GetFloat64(inst->inner, vr, nvr, values, nValues), inst->state);
    if (status > fmi3Warning) return status;
    /* finite inputs and parameters can still overflow a model (an input of 1e308 times a gain) */
    for (size_t i = 0; i < nvr; i++)
        if (!isfinite(values[i])) {
            say(inst, fmi3Error, "fmi3GetFloat64: %s = %g (value reference %u) is not finite: an input or parameter is "
                "out of the model's range; the instance is in %s (fmi3Reset to go on)", name_of(vr[i]), values[i],
                vr[i], STATE_NAME[ERROR_STATE]);
            return moved(inst, fmi3Error, inst->state);
        }
    return status;
}

EXPORT fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,
                                 const fmi3Float64 values[], size_t nValues)
{
    INSTANCE_OR_ERROR(c);
    if (!can_access(inst, "fmi3SetFloat64", T_REAL, setter_phase(inst), vr, nvr, values, nValues, "Float64"))
        return fmi3Error;
    for (size_t i = 0; i < nvr; i++)
        if (!isfinite(values[i])) {
            say(inst, fmi3Error, "fmi3SetFloat64: %s = %g (value reference %u): expected a finite number; the call had "
                "no effect", name_of(vr[i]), values[i], vr[i]);
            return fmi3Error;
        }
    adopt_thread();
    return moved(inst, P.SetFloat64(inst->inner, vr, nvr, values, nValues), inst->state);
}

#define GETTER(name, kind, type)                                                                     \
    EXPORT fmi3Status fmi3Get##name(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, type values[], \
                                    size_t nValues)                                                  \
    {                                                                                                \
        INSTANCE_OR_ERROR(c);                                                                        \
        if (!can_access(inst, "fmi3Get" #name, kind, -1, vr, nvr, values, nValues, #name)) return fmi3Error; \
        adopt_thread();                                                                              \
        return moved(inst, P.Get##name(inst->inner, vr, nvr, values, nValues), inst->state);         \
    }
#define SETTER(name, kind, type)                                                                     \
    EXPORT fmi3Status fmi3Set##name(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,       \
                                    const type values[], size_t nValues)                             \
    {                                                                                                \
        INSTANCE_OR_ERROR(c);                                                                        \
        if (!can_access(inst, "fmi3Set" #name, kind, setter_phase(inst), vr, nvr, values, nValues, #name)) \
            return fmi3Error;                                                                        \
        adopt_thread();                                                                              \
        return moved(inst, P.Set##name(inst->inner, vr, nvr, values, nValues), inst->state);         \
    }
GETTER(Int32, T_INTEGER, fmi3Int32)
GETTER(Boolean, T_BOOLEAN, fmi3Boolean)
GETTER(String, T_STRING, fmi3String)
SETTER(Int32, T_INTEGER, fmi3Int32)
SETTER(Boolean, T_BOOLEAN, fmi3Boolean)
SETTER(String, T_STRING, fmi3String)
#undef GETTER
#undef SETTER

/* ---- what the models do not have: refused here (pythonfmu3 would abort the process) ------------ */
static fmi3Status not_here(fmi3Instance c, const char *call, const char *why)
{
    INSTANCE_OR_ERROR(c);
    say(inst, fmi3Error, "%s: not supported: %s; the call had no effect", call, why);
    return fmi3Error;
}

#define NO_TYPE(name, type)                                                                          \
    EXPORT fmi3Status fmi3Get##name(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, type values[], \
                                    size_t nValues)                                                  \
    {                                                                                                \
        (void)vr, (void)values, (void)nValues;                                                       \
        return nvr == 0 && instance_of(c) ? fmi3OK                                                   \
                                          : not_here(c, "fmi3Get" #name, "this FMU has no " #name " variables"); \
    }                                                                                                \
    EXPORT fmi3Status fmi3Set##name(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr,       \
                                    const type values[], size_t nValues)                             \
    {                                                                                                \
        (void)vr, (void)values, (void)nValues;                                                       \
        return nvr == 0 && instance_of(c) ? fmi3OK                                                   \
                                          : not_here(c, "fmi3Set" #name, "this FMU has no " #name " variables"); \
    }
NO_TYPE(Float32, fmi3Float32)
NO_TYPE(Int8, fmi3Int8)
NO_TYPE(UInt8, fmi3UInt8)
NO_TYPE(Int16, fmi3Int16)
NO_TYPE(UInt16, fmi3UInt16)
NO_TYPE(UInt32, fmi3UInt32)
NO_TYPE(Int64, fmi3Int64)
NO_TYPE(UInt64, fmi3UInt64)
#undef NO_TYPE

/* their arguments are not used: -Wunused-parameter is off for them */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#define NOT_HERE(name, why, params)                                                                  \
    EXPORT fmi3Status fmi3##name params { return not_here(instance, "fmi3" #name, why); }
#define STATE_WHY "this FMU cannot save and restore its state (canGetAndSetFMUState = false)"
#define CLOCK_WHY "this FMU has no clocks"
#define ME_WHY "this FMU is for co-simulation only"
NOT_HERE(GetBinary, "this FMU has no Binary variables",
         (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, size_t sizes[], fmi3Binary values[],
          size_t nValues))
NOT_HERE(SetBinary, "this FMU has no Binary variables",
         (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const size_t sizes[],
          const fmi3Binary values[], size_t nValues))
NOT_HERE(GetClock, CLOCK_WHY, (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Clock values[]))
NOT_HERE(SetClock, CLOCK_WHY,
         (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Clock values[]))
NOT_HERE(GetFMUState, STATE_WHY, (fmi3Instance instance, fmi3FMUState *state))
NOT_HERE(SetFMUState, STATE_WHY, (fmi3Instance instance, fmi3FMUState state))
NOT_HERE(FreeFMUState, STATE_WHY, (fmi3Instance instance, fmi3FMUState *state))
NOT_HERE(SerializedFMUStateSize, STATE_WHY, (fmi3Instance instance, fmi3FMUState state, size_t *size))
NOT_HERE(SerializeFMUState, STATE_WHY, (fmi3Instance instance, fmi3FMUState state, fmi3Byte bytes[], size_t size))
NOT_HERE(DeserializeFMUState, STATE_WHY,
         (fmi3Instance instance, const fmi3Byte bytes[], size_t size, fmi3FMUState *state))
NOT_HERE(GetNumberOfVariableDependencies, "this FMU declares no dependencies",
         (fmi3Instance instance, fmi3ValueReference vr, size_t *n))
NOT_HERE(GetVariableDependencies, "this FMU declares no dependencies",
         (fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
          fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
          fmi3DependencyKind dependencyKinds[], size_t nDependencies))
NOT_HERE(GetDirectionalDerivative, "this FMU provides no directional derivatives",
         (fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
          const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
          fmi3Float64 sensitivity[], size_t nSensitivity))
NOT_HERE(GetAdjointDerivative, "this FMU provides no adjoint derivatives",
         (fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
          const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
          fmi3Float64 sensitivity[], size_t nSensitivity))
NOT_HERE(EnterConfigurationMode, "this FMU has no structural parameters", (fmi3Instance instance))
NOT_HERE(ExitConfigurationMode, "this FMU has no structural parameters", (fmi3Instance instance))
NOT_HERE(GetIntervalDecimal, CLOCK_WHY,
         (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 intervals[],
          fmi3IntervalQualifier qualifiers[]))
NOT_HERE(GetIntervalFraction, CLOCK_WHY,
         (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
          fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]))
NOT_HERE(GetShiftDecimal, CLOCK_WHY,
         (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 shifts[]))
NOT_HERE(GetShiftFraction, CLOCK_WHY,
         (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, fmi3UInt64 counters[],
          fmi3UInt64 resolutions[]))
NOT_HERE(SetIntervalDecimal, CLOCK_WHY,
         (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 intervals[]))
NOT_HERE(SetIntervalFraction, CLOCK_WHY,
         (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[],
          const fmi3UInt64 resolutions[]))
NOT_HERE(SetShiftDecimal, CLOCK_WHY,
         (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 shifts[]))
NOT_HERE(SetShiftFraction, CLOCK_WHY,
         (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3UInt64 counters[],
          const fmi3UInt64 resolutions[]))
NOT_HERE(EvaluateDiscreteStates, CLOCK_WHY, (fmi3Instance instance))
NOT_HERE(UpdateDiscreteStates, "this FMU has no event mode",
         (fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate, fmi3Boolean *terminateSimulation,
          fmi3Boolean *nominalsChanged, fmi3Boolean *valuesChanged, fmi3Boolean *nextEventTimeDefined,
          fmi3Float64 *nextEventTime))
NOT_HERE(EnterEventMode, "this FMU has no event mode", (fmi3Instance instance))
NOT_HERE(EnterStepMode, "this FMU has no event mode (it is in Step Mode after initialization)",
         (fmi3Instance instance))
NOT_HERE(GetOutputDerivatives, "this FMU provides no output derivatives",
         (fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, const fmi3Int32 orders[],
          fmi3Float64 values[], size_t nValues))
NOT_HERE(ActivateModelPartition, ME_WHY,
         (fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime))
NOT_HERE(EnterContinuousTimeMode, ME_WHY, (fmi3Instance instance))
NOT_HERE(CompletedIntegratorStep, ME_WHY,
         (fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *enterEventMode,
          fmi3Boolean *terminateSimulation))
NOT_HERE(SetTime, ME_WHY, (fmi3Instance instance, fmi3Float64 time))
NOT_HERE(SetContinuousStates, ME_WHY, (fmi3Instance instance, const fmi3Float64 states[], size_t n))
NOT_HERE(GetContinuousStateDerivatives, ME_WHY, (fmi3Instance instance, fmi3Float64 derivatives[], size_t n))
NOT_HERE(GetEventIndicators, ME_WHY, (fmi3Instance instance, fmi3Float64 indicators[], size_t n))
NOT_HERE(GetContinuousStates, ME_WHY, (fmi3Instance instance, fmi3Float64 states[], size_t n))
NOT_HERE(GetNominalsOfContinuousStates, ME_WHY, (fmi3Instance instance, fmi3Float64 nominals[], size_t n))
NOT_HERE(GetNumberOfEventIndicators, ME_WHY, (fmi3Instance instance, size_t *n))
NOT_HERE(GetNumberOfContinuousStates, ME_WHY, (fmi3Instance instance, size_t *n))
#undef NOT_HERE
#pragma GCC diagnostic pop

EXPORT fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                                 fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                                 fmi3InstanceEnvironment instanceEnvironment,
                                                 fmi3LogMessageCallback logMessage)
{
    (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    say_to(logMessage, instanceEnvironment, instanceName, fmi3Error,
           "fmi3InstantiateModelExchange: this FMU is for co-simulation only");
    return NULL;
}

EXPORT fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                                      fmi3String resourcePath, fmi3Boolean visible,
                                                      fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                                      fmi3LogMessageCallback logMessage, void *clockUpdate,
                                                      void *lockPreemption, void *unlockPreemption)
{
    (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn, (void)clockUpdate,
        (void)lockPreemption, (void)unlockPreemption;
    say_to(logMessage, instanceEnvironment, instanceName, fmi3Error,
           "fmi3InstantiateScheduledExecution: this FMU is for co-simulation only");
    return NULL;
}
