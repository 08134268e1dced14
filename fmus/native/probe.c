/*
 * The smallest FMI 2.0 and FMI 3.0 host: can an FMU load and step in a process that is not
 * Python?  `teleop doctor` compiles it (cc probe.c -ldl) and runs it in a clean environment.
 *
 *   probe BINARY GUID RESOURCES
 *
 * dlopens BINARY (binaries/linux64/<modelIdentifier>.so of an unpacked FMI 2.0 FMU, RESOURCES its
 * resource URI; binaries/x86_64-linux/... of an FMI 3.0 FMU, GUID its instantiation token and
 * RESOURCES the resources folder's path), instantiates it with logging on, takes 5 steps of
 * 1 ms, terminates and frees it. Prints every log message ("log: STATUS: MESSAGE") and, when all
 * went well, "ok: 5 steps". Exit code 0 when it went well, 1 otherwise.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>

typedef void *fmi2Component;
typedef int fmi2Status; /* 0 is fmi2OK */
typedef struct {
    void (*logger)(void *, const char *, fmi2Status, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *componentEnvironment;
} fmi2CallbackFunctions;

static void logger(void *env, const char *instance, fmi2Status status, const char *category, const char *message, ...)
{
    char text[8192];
    va_list ap;
    (void)env, (void)instance, (void)category;
    va_start(ap, message);
    vsnprintf(text, sizeof text, message ? message : "", ap);
    va_end(ap);
    printf("log: %d: %s\n", status, text);
}

static void logger3(void *env, int status, const char *category, const char *message)
{
    (void)env, (void)category;
    printf("log: %d: %s\n", status, message ? message : "");
}

static int report(int k, int ok)
{
    if (ok) printf("ok: %d steps\n", k);
    else printf("failed after %d steps\n", k);
    return ok ? 0 : 1;
}

static int probe3(void *dll, const char *token, const char *resources)
{
    void *(*instantiate)(const char *, const char *, const char *, bool, bool, bool, bool, const unsigned *, size_t,
                         void *, void (*)(void *, int, const char *, const char *), void *);
    int (*enter)(void *, bool, double, double, bool, double), (*leave)(void *), (*terminate)(void *);
    int (*step)(void *, double, double, bool, bool *, bool *, bool *, double *);
    void (*release)(void *);
    *(void **)&instantiate = dlsym(dll, "fmi3InstantiateCoSimulation");
    *(void **)&enter = dlsym(dll, "fmi3EnterInitializationMode");
    *(void **)&leave = dlsym(dll, "fmi3ExitInitializationMode");
    *(void **)&step = dlsym(dll, "fmi3DoStep");
    *(void **)&terminate = dlsym(dll, "fmi3Terminate");
    *(void **)&release = dlsym(dll, "fmi3FreeInstance");
    if (!instantiate || !enter || !leave || !step || !terminate || !release) {
        printf("not an FMI 3.0 co-simulation library\n");
        return 1;
    }
    void *c = instantiate("probe", token, resources, false, true, false, false, NULL, 0, NULL, logger3, NULL);
    if (!c) {
        printf("fmi3InstantiateCoSimulation returned NULL\n");
        return 1;
    }
    int k = 0;
    bool event, stop, early;
    double reached;
    if (enter(c, false, 0.0, 0.0, true, 0.005) == 0 && leave(c) == 0)
        while (k < 5 && step(c, k * 1e-3, 1e-3, true, &event, &stop, &early, &reached) == 0) k++;
    int ok = k == 5 && terminate(c) == 0;
    release(c);
    return report(k, ok);
}

int main(int argc, char **argv)
{
    if (argc != 4) {
        fprintf(stderr, "usage: %s BINARY GUID RESOURCES\n", argv[0]);
        return 1;
    }
    void *dll = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!dll) {
        printf("dlopen failed: %s\n", dlerror());
        return 1;
    }
    if (!dlsym(dll, "fmi2Instantiate")) return probe3(dll, argv[2], argv[3]);
    fmi2Component (*instantiate)(const char *, int, const char *, const char *, const fmi2CallbackFunctions *, int,
                                 int);
    fmi2Status (*setup)(fmi2Component, int, double, double, int, double);
    fmi2Status (*enter)(fmi2Component), (*leave)(fmi2Component), (*terminate)(fmi2Component);
    fmi2Status (*step)(fmi2Component, double, double, int);
    void (*release)(fmi2Component);
    *(void **)&instantiate = dlsym(dll, "fmi2Instantiate");
    *(void **)&setup = dlsym(dll, "fmi2SetupExperiment");
    *(void **)&enter = dlsym(dll, "fmi2EnterInitializationMode");
    *(void **)&leave = dlsym(dll, "fmi2ExitInitializationMode");
    *(void **)&step = dlsym(dll, "fmi2DoStep");
    *(void **)&terminate = dlsym(dll, "fmi2Terminate");
    *(void **)&release = dlsym(dll, "fmi2FreeInstance");
    if (!instantiate || !setup || !enter || !leave || !step || !terminate || !release) {
        printf("not an FMI 2.0 or FMI 3.0 co-simulation library: %s\n", argv[1]);
        return 1;
    }
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate("probe", 1, argv[2], argv[3], &callbacks, 0, 1);
    if (!c) {
        printf("fmi2Instantiate returned NULL\n");
        return 1;
    }
    int k = 0;
    if (setup(c, 0, 0.0, 0.0, 1, 0.005) == 0 && enter(c) == 0 && leave(c) == 0)
        while (k < 5 && step(c, k * 1e-3, 1e-3, 1) == 0) k++;
    int ok = k == 5 && terminate(c) == 0;
    release(c);
    return report(k, ok);
}
