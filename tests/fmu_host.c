/* A minimal FMI 2.0 co-simulation master in C: a host that is not Python, as OMSimulator or
 * Simulink's FMU Import block is.  It loads the FMU's binary, instantiates it, holds a torque
 * on torque_nm for n steps and prints the time and alpha_rad after each; the FMU's log goes to
 * stderr.  Used by tests/test_fmu.py to check the FMU in an interpreter the FMU starts itself.
 *
 * usage: fmu_host UNZIPPED_DIR MODEL_IDENTIFIER GUID VR_TORQUE VR_ALPHA TORQUE_NM STEP_S N
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

typedef void *fmi2Component;
typedef int fmi2Status;
typedef unsigned int fmi2ValueReference;
typedef void (*Logger)(void *, const char *, fmi2Status, const char *, const char *, ...);
typedef struct {
    Logger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *componentEnvironment;
} Callbacks;

static void logger(void *env, const char *name, fmi2Status status, const char *category,
                   const char *message, ...) {
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%d] ", status);
    vfprintf(stderr, message, args);
    fprintf(stderr, "\n");
    va_end(args);
}

typedef fmi2Component (*Instantiate)(const char *, int, const char *, const char *,
                                     const Callbacks *, int, int);
typedef fmi2Status (*Setup)(fmi2Component, int, double, double, int, double);
typedef fmi2Status (*Mode)(fmi2Component);
typedef fmi2Status (*SetReal)(fmi2Component, const fmi2ValueReference *, size_t,
                              const double *);
typedef fmi2Status (*GetReal)(fmi2Component, const fmi2ValueReference *, size_t, double *);
typedef fmi2Status (*DoStep)(fmi2Component, double, double, int);
typedef void (*Free)(fmi2Component);

#define LOAD(type, name) type name = (type)dlsym(lib, #name); \
    if (!name) { fprintf(stderr, "missing %s\n", #name); return 2; }
#define CHECK(call) if ((status = (call)) > 1) { \
    fprintf(stderr, "%s failed: %d\n", #call, status); return 1; }

int main(int argc, char **argv) {
    if (argc != 9) { fprintf(stderr, "usage: see the source\n"); return 2; }
    char path[4096], resources[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", argv[1], argv[2]);
    snprintf(resources, sizeof resources, "file://%s/resources", argv[1]);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    LOAD(Instantiate, fmi2Instantiate)
    LOAD(Setup, fmi2SetupExperiment)
    LOAD(Mode, fmi2EnterInitializationMode)
    LOAD(Mode, fmi2ExitInitializationMode)
    LOAD(SetReal, fmi2SetReal)
    LOAD(GetReal, fmi2GetReal)
    LOAD(DoStep, fmi2DoStep)
    LOAD(Mode, fmi2Terminate)
    LOAD(Free, fmi2FreeInstance)
    Callbacks callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("host", 1, argv[3], resources, &callbacks, 0, 1);
    if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 1; }
    fmi2ValueReference torque_vr = (fmi2ValueReference)atoi(argv[4]);
    fmi2ValueReference alpha_vr = (fmi2ValueReference)atoi(argv[5]);
    double torque = atof(argv[6]), h = atof(argv[7]), alpha = 0.0;
    int n = atoi(argv[8]);
    fmi2Status status;
    CHECK(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0))
    CHECK(fmi2EnterInitializationMode(c))
    CHECK(fmi2ExitInitializationMode(c))
    CHECK(fmi2SetReal(c, &torque_vr, 1, &torque))
    for (int k = 0; k < n; k++) {
        CHECK(fmi2DoStep(c, k * h, h, 1))
        CHECK(fmi2GetReal(c, &alpha_vr, 1, &alpha))
        printf("%.17g %.17g\n", (k + 1) * h, alpha);
    }
    CHECK(fmi2Terminate(c))
    fmi2FreeInstance(c);
    return 0;
}
