/* rebcosim status shim: the FMU's model binary in front of pythonfmu's wrapper (linux64).
 *
 * Why: pythonfmu 0.7's C++ wrapper turns every Python exception into pythonfmu::fatal_error
 * (PySlaveInstance.cpp, handle_py_exception), and fmi2.cpp returns fmi2Fatal for it; it ignores the
 * return value of setup_experiment / enter_initialization_mode / exit_initialization_mode. An invalid
 * parameter must end initialisation with fmi2Error (FMI 2.0 spec §2.1.3: the instance is unusable, the
 * host may free or reset it, other instances are unaffected), not fmi2Fatal (every instance is corrupt).
 *
 * How: this library exports every FMI 2.0 co-simulation function. Each one forwards to pythonfmu's wrapper,
 * libpythonfmu-export.so beside this file (loaded by its path, so each FMU keeps its own copy, exactly as a
 * stock pythonfmu FMU). The three initialisation calls return fmi2Error instead of fmi2Fatal when the
 * Python slave reported, by calling rebcosim_report_error() through ctypes just before raising, that the
 * failure is a user error (an invalid parameter) on this thread. Every other status passes unchanged.
 *
 * Written for rebcosim (fmus/build.py compiles it); no code from pythonfmu.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>

typedef void* fmi2Component;
typedef void* fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef const char* fmi2String;
typedef char fmi2Byte;
typedef int fmi2Status; /* enum: fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending */
typedef int fmi2Type;
typedef int fmi2StatusKind;
typedef void (*fmi2Logger)(void*, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef struct {
    fmi2Logger logger;
    void* allocateMemory;
    void* freeMemory;
    void* stepFinished;
    void* componentEnvironment;
} fmi2CallbackFunctions;

enum { FMI2_ERROR = 3, FMI2_FATAL = 4 };

#define WRAPPED_LIBRARY "libpythonfmu-export.so"

static void* wrapped;                 /* handle of pythonfmu's wrapper */
static char load_error[8192];         /* why it could not be loaded ("" when loaded) */
static __thread int user_error;       /* set by rebcosim_report_error during the current call */

/* Called by the Python slave (ctypes) right before it raises for an invalid parameter. */
void rebcosim_report_error(void) { user_error = 1; }

/* 1 if this library forwards to pythonfmu (the Python side checks it is talking to a shim). */
int rebcosim_status_shim_version(void) { return 1; }

__attribute__((constructor)) static void load_wrapped(void)
{
    Dl_info info;
    char path[4096];
    if (!dladdr((void*)&load_wrapped, &info) || info.dli_fname == NULL) {
        snprintf(load_error, sizeof load_error, "rebcosim status shim: dladdr failed");
        return;
    }
    const char* slash = strrchr(info.dli_fname, '/');
    size_t dir = slash ? (size_t)(slash - info.dli_fname + 1) : 0;
    if (dir + sizeof WRAPPED_LIBRARY > sizeof path) {
        snprintf(load_error, sizeof load_error, "rebcosim status shim: path too long");
        return;
    }
    memcpy(path, info.dli_fname, dir);
    memcpy(path + dir, WRAPPED_LIBRARY, sizeof WRAPPED_LIBRARY);
    wrapped = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (wrapped == NULL) {
        snprintf(load_error, sizeof load_error, "rebcosim status shim: cannot load %s: %s", path, dlerror());
    }
}

__attribute__((destructor)) static void unload_wrapped(void)
{
    if (wrapped != NULL) dlclose(wrapped); /* as a stock FMU: the wrapper unloads with the model binary */
}

static void* resolve(const char* name)
{
    return wrapped ? dlsym(wrapped, name) : NULL;
}

/* A forwarder: the wrapped function, looked up once; fmi2Fatal if it is missing. */
#define FORWARD(name, params, args)                                  \
    fmi2Status name params                                           \
    {                                                                \
        static fmi2Status(*target) params;                           \
        if (target == NULL) target = (fmi2Status(*) params)resolve(#name); \
        if (target == NULL) return FMI2_FATAL;                       \
        return target args;                                          \
    }

/* A forwarder that turns fmi2Fatal into fmi2Error when the slave reported a user error. */
#define FORWARD_USER_ERROR(name, params, args)                       \
    fmi2Status name params                                           \
    {                                                                \
        static fmi2Status(*target) params;                           \
        if (target == NULL) target = (fmi2Status(*) params)resolve(#name); \
        if (target == NULL) return FMI2_FATAL;                       \
        user_error = 0;                                              \
        fmi2Status status = target args;                             \
        if (status == FMI2_FATAL && user_error) status = FMI2_ERROR; \
        user_error = 0;                                              \
        return status;                                               \
    }

const char* fmi2GetTypesPlatform(void) { return "default"; }

const char* fmi2GetVersion(void) { return "2.0"; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions* functions, fmi2Boolean visible, fmi2Boolean loggingOn)
{
    fmi2Component (*target)(fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions*,
                            fmi2Boolean, fmi2Boolean) = resolve("fmi2Instantiate");
    if (target == NULL) {
        if (functions != NULL && functions->logger != NULL) {
            functions->logger(functions->componentEnvironment, instanceName, FMI2_FATAL, "logStatusFatal", "%s",
                              load_error[0] ? load_error : "rebcosim status shim: fmi2Instantiate not found");
        }
        return NULL;
    }
    return target(instanceName, fmuType, guid, resources, functions, visible, loggingOn);
}

void fmi2FreeInstance(fmi2Component c)
{
    void (*target)(fmi2Component) = resolve("fmi2FreeInstance");
    if (target != NULL) target(c);
}

FORWARD(fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String categories[]),
        (c, on, n, categories))
FORWARD_USER_ERROR(fmi2SetupExperiment,
                   (fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real start, fmi2Boolean stopDefined,
                    fmi2Real stop),
                   (c, tolDefined, tol, start, stopDefined, stop))
FORWARD_USER_ERROR(fmi2EnterInitializationMode, (fmi2Component c), (c))
FORWARD_USER_ERROR(fmi2ExitInitializationMode, (fmi2Component c), (c))
FORWARD(fmi2Terminate, (fmi2Component c), (c))
FORWARD(fmi2Reset, (fmi2Component c), (c))
FORWARD(fmi2GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]), (c, vr, n, v))
FORWARD(fmi2GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]), (c, vr, n, v))
FORWARD(fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]), (c, vr, n, v))
FORWARD(fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]), (c, vr, n, v))
FORWARD(fmi2SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]), (c, vr, n, v))
FORWARD(fmi2SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]),
        (c, vr, n, v))
FORWARD(fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]),
        (c, vr, n, v))
FORWARD(fmi2SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]),
        (c, vr, n, v))
FORWARD(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate* s), (c, s))
FORWARD(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))
FORWARD(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate* s), (c, s))
FORWARD(fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t* size), (c, s, size))
FORWARD(fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte bytes[], size_t size), (c, s, bytes, size))
FORWARD(fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate* s),
        (c, bytes, size, s))
FORWARD(fmi2GetDirectionalDerivative,
        (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz,
         const fmi2Real dv[], fmi2Real dz[]),
        (c, u, nu, z, nz, dv, dz))
FORWARD(fmi2SetRealInputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[], const fmi2Real v[]),
        (c, vr, n, order, v))
FORWARD(fmi2GetRealOutputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[], fmi2Real v[]),
        (c, vr, n, order, v))
FORWARD(fmi2DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior), (c, t, h, noSetPrior))
FORWARD(fmi2CancelStep, (fmi2Component c), (c))
FORWARD(fmi2GetStatus, (fmi2Component c, fmi2StatusKind s, fmi2Status* v), (c, s, v))
FORWARD(fmi2GetRealStatus, (fmi2Component c, fmi2StatusKind s, fmi2Real* v), (c, s, v))
FORWARD(fmi2GetIntegerStatus, (fmi2Component c, fmi2StatusKind s, fmi2Integer* v), (c, s, v))
FORWARD(fmi2GetBooleanStatus, (fmi2Component c, fmi2StatusKind s, fmi2Boolean* v), (c, s, v))
FORWARD(fmi2GetStringStatus, (fmi2Component c, fmi2StatusKind s, fmi2String* v), (c, s, v))
