/* rebcosim's FMI 2.0 co-simulation wrapper for a Python slave (linux64 model binary of both FMUs).
 *
 * Why not pythonfmu's own binary: pythonfmu 0.7.0's C++ wrapper (libpythonfmu-export.so, NTNU-IHB/PythonFMU
 * commit f301adc, pythonfmu-export/src/pythonfmu) has three memory faults that crash a Python host:
 *   - PySlaveInstance.cpp findClass Py_DECREFs the entry module's __dict__, a borrowed reference, on every
 *     fmi2Instantiate (the module's globals are freed while the module still points to them);
 *   - after a Python exception, handle_py_exception releases the instance, its class and its log queue, and
 *     fmi2FreeInstance / fmi2Reset release them a second time;
 *   - its library destructor (finalizePythonInterpreter) resets a static std::shared_ptr after the C++ static
 *     destructors freed it, corrupting the heap at process exit (valgrind: "Invalid read ... free'd by
 *     __run_exit_handlers").
 * It also turns every Python exception into fmi2Fatal, so an invalid parameter could not end initialisation
 * with fmi2Error (FMI 2.0 §2.1.3).
 *
 * What this is: the same contract towards the Python side as pythonfmu (the slave class of pythonfmu's
 * ``slavemodule.txt`` module, built with instance_name / resources / visible, and its methods do_step, get_real,
 * set_real, ..., _get_fmu_state, _set_fmu_state, _fmu_state_to_bytes, _fmu_state_from_bytes, _get_log_queue),
 * written in C with each reference owned exactly once, no static C++ objects and no interpreter finalisation.
 * Differences from pythonfmu, all deliberate:
 *   - the slave is also given ``rebcosim_wrapper=2`` so that it knows no reference compensation is needed;
 *   - an exception in setup_experiment / enter_ / exit_initialization_mode returns fmi2Error when the slave
 *     reported a user error first (rebcosim_report_error(), called through ctypes just before raising);
 *     every other exception returns fmi2Fatal, as pythonfmu; the instance stays valid for fmi2FreeInstance;
 *   - a logged message is the host logger's format with each '%' doubled (no stray conversion specifiers);
 *   - fmi2GetFMUstate with a non-NULL state updates it in place (FMI 2.0 §2.1.8); fmi2FreeFMUstate sets it NULL.
 * Log messages reach the host only with debug logging on (fmi2Instantiate's loggingOn or fmi2SetDebugLogging,
 * optionally filtered by category), as pythonfmu's PyLogger.
 *
 * The host process must provide Python (as fmpy, libcosimpy and ecospy hosts do); in a host without a running
 * interpreter this library initialises one (the Python symbols must then be global, e.g. LD_PRELOAD of
 * libpython) and never finalises it. Compiled by fmus/shim.py against the stable ABI (Py_LIMITED_API 3.10).
 * Written for rebcosim; no code from pythonfmu.
 */
#define Py_LIMITED_API 0x030A0000
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void* fmi2Component;
typedef void* fmi2ComponentEnvironment;
typedef void* fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char* fmi2String;
typedef char fmi2Byte;
typedef int fmi2Status;
typedef int fmi2Type;
typedef int fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void* allocateMemory;
    void* freeMemory;
    void* stepFinished;
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

enum { OK = 0, WARNING = 1, DISCARD = 2, ERROR = 3, FATAL = 4 };
enum { LAST_SUCCESSFUL_TIME = 2, TERMINATED = 3 }; /* fmi2StatusKind */
#define EXPORT __attribute__((visibility("default")))

static __thread int user_error; /* set by rebcosim_report_error during the current call */

EXPORT void rebcosim_report_error(void) { user_error = 1; }

EXPORT int rebcosim_status_shim_version(void) { return 2; } /* 2: this wrapper (1 was a forwarding shim) */

typedef struct {
    PyObject* obj;   /* what _get_fmu_state returned */
    PyObject* bytes; /* its serialisation, between fmi2SerializedFMUstateSize and fmi2SerializeFMUstate */
} State;

typedef struct {
    char* name;
    char* resources;
    fmi2CallbackFunctions callbacks;
    int logging;
    char** categories; /* debug-logging filter (NULL: every category) */
    size_t ncategories;
    PyObject* cls;
    PyObject* slave;
    PyObject* log_queue; /* the slave's _get_log_queue() list, taken once per slave object (as pythonfmu) */
    PyObject* strings; /* the str list of the last fmi2GetString: its UTF-8 buffers stay valid until the next */
    int visible;
    double last_successful_time;
} Instance;

static char* copy_string(const char* s)
{
    size_t n = strlen(s ? s : "") + 1;
    char* out = malloc(n);
    if (out) memcpy(out, s ? s : "", n);
    return out;
}

static int category_enabled(const Instance* inst, const char* category)
{
    if (!inst->logging) return 0;
    if (inst->ncategories == 0) return 1;
    for (size_t i = 0; i < inst->ncategories; i++) {
        if (strcmp(inst->categories[i], category ? category : "") == 0) return 1;
    }
    return 0;
}

/* The message is the logger's format argument (FMI 2.0 §2.1.5), with each '%' doubled so that a host that
 * formats it prints it unchanged and one that does not (fmpy) never reads a stray conversion. */
static void host_log(const Instance* inst, fmi2Status status, const char* category, const char* message)
{
    if (inst->callbacks.logger == NULL || !category_enabled(inst, category)) return;
    size_t n = 1;
    for (const char* p = message; *p; p++) n += (*p == '%') ? 2 : 1;
    char* format = malloc(n);
    if (format == NULL) return;
    char* q = format;
    for (const char* p = message; *p; p++) {
        *q++ = *p;
        if (*p == '%') *q++ = '%';
    }
    *q = '\0';
    inst->callbacks.logger(inst->callbacks.componentEnvironment, inst->name, status, category ? category : "",
                           format);
    free(format);
}

/* Pass the slave's queued LogMsg(status, category, msg) objects to the host, then empty the queue. The
 * pending Python exception, if any, is kept aside meanwhile. */
static void drain_log(Instance* inst)
{
    PyObject* queue = inst->log_queue;
    if (queue == NULL || !PyList_Check(queue) || PyList_Size(queue) == 0) return;
    PyObject *type, *value, *traceback;
    PyErr_Fetch(&type, &value, &traceback);
    {
        Py_ssize_t n = PyList_Size(queue);
        for (Py_ssize_t i = 0; i < n; i++) {
            PyObject* item = PyList_GetItem(queue, i); /* borrowed */
            PyObject* status = PyObject_GetAttrString(item, "status");
            PyObject* category = PyObject_GetAttrString(item, "category");
            PyObject* msg = PyObject_GetAttrString(item, "msg");
            PyObject* msg_str = msg ? PyObject_Str(msg) : NULL;
            long s = status ? PyLong_AsLong(status) : OK;
            const char* cat = (category && PyUnicode_Check(category)) ? PyUnicode_AsUTF8AndSize(category, NULL) : "";
            const char* text = msg_str ? PyUnicode_AsUTF8AndSize(msg_str, NULL) : NULL;
            PyErr_Clear();
            host_log(inst, (fmi2Status)(s < OK || s > FATAL ? OK : s), cat ? cat : "", text ? text : "(unprintable)");
            Py_XDECREF(status);
            Py_XDECREF(category);
            Py_XDECREF(msg);
            Py_XDECREF(msg_str);
        }
        PyList_SetSlice(queue, 0, n, NULL);
    }
    PyErr_Clear();
    PyErr_Restore(type, value, traceback);
}

/* Consume the pending Python exception: log it with `status` as "<where>: <Type>: <message>"; returns status. */
static fmi2Status exception_status(Instance* inst, const char* where, fmi2Status status)
{
    PyObject *type, *value, *traceback;
    PyErr_Fetch(&type, &value, &traceback);
    PyErr_NormalizeException(&type, &value, &traceback);
    PyObject* type_name = type ? PyObject_GetAttrString(type, "__name__") : NULL;
    PyObject* text = value ? PyObject_Str(value) : NULL;
    const char* tn = type_name && PyUnicode_Check(type_name) ? PyUnicode_AsUTF8AndSize(type_name, NULL) : NULL;
    const char* tx = text ? PyUnicode_AsUTF8AndSize(text, NULL) : NULL;
    PyErr_Clear();
    size_t n = strlen(where) + strlen(tn ? tn : "Exception") + strlen(tx ? tx : "") + 8;
    char* message = malloc(n);
    if (message) {
        snprintf(message, n, "%s: %s: %s", where, tn ? tn : "Exception", tx ? tx : "");
        host_log(inst, status, status == FATAL ? "logStatusFatal" : "logStatusError", message);
        free(message);
    }
    Py_XDECREF(type_name);
    Py_XDECREF(text);
    Py_XDECREF(type);
    Py_XDECREF(value);
    Py_XDECREF(traceback);
    return status;
}

/* The status of a call whose Python result is `result` (a new reference or NULL), after draining the log. */
static fmi2Status finish(Instance* inst, PyObject* result, const char* where, int may_be_user_error)
{
    drain_log(inst);
    if (result == NULL) {
        fmi2Status status = (may_be_user_error && user_error) ? ERROR : FATAL;
        user_error = 0;
        return exception_status(inst, where, status);
    }
    Py_DECREF(result);
    return OK;
}

static PyObject* vr_list(const fmi2ValueReference vr[], size_t n)
{
    PyObject* list = PyList_New((Py_ssize_t)n);
    if (list == NULL) return NULL;
    for (size_t i = 0; i < n; i++) {
        PyObject* item = PyLong_FromUnsignedLong(vr[i]);
        if (item == NULL) {
            Py_DECREF(list);
            return NULL;
        }
        PyList_SetItem(list, (Py_ssize_t)i, item); /* steals item */
    }
    return list;
}

/* ------------------------------------------------------------------ instantiation */

/* The local path of a resourceLocation URI (file:///a%20b/ → /a b). */
static char* resource_path(const char* uri)
{
    const char* p = uri ? uri : "";
    if (strncmp(p, "file://", 7) == 0) {
        p += 7;
        if (strncmp(p, "localhost/", 10) == 0) p += 9;
    } else if (strncmp(p, "file:", 5) == 0) {
        p += 5;
    }
    char* out = malloc(strlen(p) + 1);
    if (out == NULL) return NULL;
    size_t k = 0;
    for (size_t i = 0; p[i]; i++) {
        unsigned int byte;
        if (p[i] == '%' && p[i + 1] && p[i + 2] && sscanf(p + i + 1, "%2x", &byte) == 1) {
            out[k++] = (char)byte;
            i += 2;
        } else {
            out[k++] = p[i];
        }
    }
    while (k > 1 && out[k - 1] == '/') k--;
    out[k] = '\0';
    return out;
}

/* The slave class: in the module named by resources/slavemodule.txt, the class derived from pythonfmu's
 * Fmi2Slave and defined in that module with the longest method resolution order. New reference or NULL. */
static PyObject* find_slave_class(const char* resources, char* error, size_t error_size)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/slavemodule.txt", resources);
    FILE* f = fopen(path, "r");
    if (f == NULL) {
        snprintf(error, error_size, "cannot open %s", path);
        return NULL;
    }
    char module_name[512] = {0};
    if (fgets(module_name, sizeof module_name, f) == NULL) module_name[0] = '\0';
    fclose(f);
    module_name[strcspn(module_name, "\r\n")] = '\0';
    if (module_name[0] == '\0') {
        snprintf(error, error_size, "%s names no module", path);
        return NULL;
    }
    PyObject* module = PyImport_ImportModule(module_name);
    if (module == NULL) return NULL;
    PyObject* base_module = PyImport_ImportModule("pythonfmu.fmi2slave");
    PyObject* base = base_module ? PyObject_GetAttrString(base_module, "Fmi2Slave") : NULL;
    Py_XDECREF(base_module);
    PyObject* dict = PyModule_GetDict(module); /* borrowed */
    PyObject* best = NULL;
    Py_ssize_t best_depth = -1;
    if (base != NULL && dict != NULL) {
        PyObject *key, *value;
        Py_ssize_t pos = 0;
        while (PyDict_Next(dict, &pos, &key, &value)) { /* borrowed key, value */
            if (!PyType_Check(value) || value == base || PyObject_IsSubclass(value, base) != 1) {
                PyErr_Clear();
                continue;
            }
            PyObject* owner = PyObject_GetAttrString(value, "__module__");
            int here = owner && PyUnicode_Check(owner) && PyUnicode_CompareWithASCIIString(owner, module_name) == 0;
            Py_XDECREF(owner);
            PyObject* mro = here ? PyObject_GetAttrString(value, "__mro__") : NULL;
            Py_ssize_t depth = mro ? PySequence_Size(mro) : -1;
            Py_XDECREF(mro);
            PyErr_Clear();
            if (depth > best_depth) {
                Py_XDECREF(best);
                Py_INCREF(value);
                best = value;
                best_depth = depth;
            }
        }
    }
    Py_XDECREF(base);
    Py_DECREF(module);
    if (best == NULL && !PyErr_Occurred()) {
        snprintf(error, error_size, "module %s defines no pythonfmu Fmi2Slave class", module_name);
    }
    return best;
}

/* The log queue of `slave` (new reference; NULL, with no exception pending, if it has none). */
static PyObject* log_queue_of(PyObject* slave)
{
    PyObject* queue = PyObject_CallMethod(slave, "_get_log_queue", NULL);
    if (queue == NULL) PyErr_Clear();
    return queue;
}

/* A new slave object of inst->cls (new reference or NULL with a Python exception). */
static PyObject* new_slave(Instance* inst)
{
    PyObject* args = PyTuple_New(0);
    PyObject* kwargs = Py_BuildValue("{s:s,s:s,s:O,s:i}", "instance_name", inst->name, "resources", inst->resources,
                                     "visible", inst->visible ? Py_True : Py_False, "rebcosim_wrapper", 2);
    PyObject* slave = (args && kwargs) ? PyObject_Call(inst->cls, args, kwargs) : NULL;
    Py_XDECREF(args);
    Py_XDECREF(kwargs);
    return slave;
}

static void free_instance_memory(Instance* inst)
{
    if (inst == NULL) return;
    for (size_t i = 0; i < inst->ncategories; i++) free(inst->categories[i]);
    free(inst->categories);
    free(inst->name);
    free(inst->resources);
    free(inst);
}

static void ensure_python(void)
{
    if (!Py_IsInitialized()) { /* a host without Python: start one, keep it (never finalised) */
        Py_InitializeEx(0);
        PyEval_SaveThread();
    }
}

EXPORT const char* fmi2GetTypesPlatform(void) { return "default"; }

EXPORT const char* fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid,
                                     fmi2String resourceLocation, const fmi2CallbackFunctions* functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn)
{
    (void)guid;
    Instance* inst = calloc(1, sizeof *inst);
    if (inst == NULL) return NULL;
    inst->name = copy_string(instanceName);
    inst->resources = resource_path(resourceLocation);
    if (functions != NULL) inst->callbacks = *functions;
    inst->logging = loggingOn != 0;
    inst->visible = visible != 0;
    inst->last_successful_time = 0.0;
    if (inst->name == NULL || inst->resources == NULL) {
        free_instance_memory(inst);
        return NULL;
    }
    if (fmuType != 1) { /* fmi2CoSimulation */
        inst->logging = 1;
        host_log(inst, FATAL, "logStatusFatal", "this FMU supports co-simulation only (fmi2CoSimulation)");
        free_instance_memory(inst);
        return NULL;
    }
    ensure_python();
    PyGILState_STATE gil = PyGILState_Ensure();
    char error[4600] = {0};
    PyObject* sys_path = PySys_GetObject("path"); /* borrowed */
    PyObject* folder = PyUnicode_FromString(inst->resources);
    if (sys_path && folder && PySequence_Contains(sys_path, folder) == 0) PyList_Insert(sys_path, 0, folder);
    Py_XDECREF(folder);
    PyErr_Clear();
    inst->cls = find_slave_class(inst->resources, error, sizeof error);
    if (inst->cls != NULL) inst->slave = new_slave(inst);
    if (inst->slave != NULL) inst->log_queue = log_queue_of(inst->slave);
    if (inst->slave == NULL) {
        inst->logging = 1; /* a failed instantiation is always reported */
        if (PyErr_Occurred()) {
            exception_status(inst, "fmi2Instantiate", FATAL);
        } else {
            host_log(inst, FATAL, "logStatusFatal", error);
        }
        Py_XDECREF(inst->cls);
        PyGILState_Release(gil);
        free_instance_memory(inst);
        return NULL;
    }
    drain_log(inst);
    PyGILState_Release(gil);
    return inst;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    Instance* inst = c;
    if (inst == NULL) return;
    PyGILState_STATE gil = PyGILState_Ensure();
    drain_log(inst);
    Py_XDECREF(inst->strings);
    Py_XDECREF(inst->log_queue);
    Py_XDECREF(inst->slave);
    Py_XDECREF(inst->cls);
    PyGILState_Release(gil);
    free_instance_memory(inst);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t n, const fmi2String categories[])
{
    Instance* inst = c;
    for (size_t i = 0; i < inst->ncategories; i++) free(inst->categories[i]);
    free(inst->categories);
    inst->categories = NULL;
    inst->ncategories = 0;
    inst->logging = loggingOn != 0;
    if (n > 0 && categories != NULL) {
        inst->categories = calloc(n, sizeof *inst->categories);
        if (inst->categories == NULL) return ERROR;
        for (size_t i = 0; i < n; i++) inst->categories[i] = copy_string(categories[i]);
        inst->ncategories = n;
    }
    return OK;
}

/* ------------------------------------------------------------------ initialisation, stepping */

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                                      fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    Instance* inst = c;
    PyGILState_STATE gil = PyGILState_Ensure();
    user_error = 0;
    PyObject* stop = stopTimeDefined ? PyFloat_FromDouble(stopTime) : (Py_INCREF(Py_None), Py_None);
    PyObject* tol = toleranceDefined ? PyFloat_FromDouble(tolerance) : (Py_INCREF(Py_None), Py_None);
    PyObject* r = PyObject_CallMethod(inst->slave, "setup_experiment", "(dOO)", startTime, stop, tol);
    Py_XDECREF(stop);
    Py_XDECREF(tol);
    fmi2Status status = finish(inst, r, "fmi2SetupExperiment", 1);
    if (status == OK) inst->last_successful_time = startTime;
    PyGILState_Release(gil);
    return status;
}

static fmi2Status call_plain(fmi2Component c, const char* method, const char* where, int may_be_user_error)
{
    Instance* inst = c;
    PyGILState_STATE gil = PyGILState_Ensure();
    user_error = 0;
    PyObject* r = PyObject_CallMethod(inst->slave, method, NULL);
    fmi2Status status = finish(inst, r, where, may_be_user_error);
    PyGILState_Release(gil);
    return status;
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    return call_plain(c, "enter_initialization_mode", "fmi2EnterInitializationMode", 1);
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    return call_plain(c, "exit_initialization_mode", "fmi2ExitInitializationMode", 1);
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c) { return call_plain(c, "terminate", "fmi2Terminate", 0); }

EXPORT fmi2Status fmi2Reset(fmi2Component c)
{
    Instance* inst = c;
    PyGILState_STATE gil = PyGILState_Ensure();
    drain_log(inst);
    Py_CLEAR(inst->strings);
    PyObject* fresh = new_slave(inst);
    fmi2Status status;
    if (fresh == NULL) {
        status = exception_status(inst, "fmi2Reset", FATAL);
    } else {
        Py_XDECREF(inst->slave);
        inst->slave = fresh;
        Py_XDECREF(inst->log_queue);
        inst->log_queue = log_queue_of(fresh);
        inst->last_successful_time = 0.0;
        drain_log(inst);
        status = OK;
    }
    PyGILState_Release(gil);
    return status;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                             fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    Instance* inst = c;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject* r = PyObject_CallMethod(inst->slave, "do_step", "(dd)", currentCommunicationPoint,
                                      communicationStepSize);
    int accepted = r ? PyObject_IsTrue(r) : -1;
    Py_XDECREF(r);
    drain_log(inst);
    fmi2Status status;
    if (accepted < 0) {
        status = exception_status(inst, "fmi2DoStep", FATAL);
    } else if (accepted) {
        inst->last_successful_time = currentCommunicationPoint + communicationStepSize;
        status = OK;
    } else {
        /* do_step returned False: the step is rejected and may be retried smaller from a restored state; the
         * slave has not ended the simulation (fmi2Terminated stays false, FMI 2.0 §4.2.3). pythonfmu's binary
         * reports every such step as the end of the simulation, which a host must then stop at. */
        inst->last_successful_time = currentCommunicationPoint;
        status = DISCARD;
    }
    PyGILState_Release(gil);
    return status;
}

/* ------------------------------------------------------------------ variables */

/* Call slave.<method>(vrs) and return its result as a list of n items (new reference or NULL). */
static PyObject* get_values(Instance* inst, const char* method, const fmi2ValueReference vr[], size_t n)
{
    PyObject* vrs = vr_list(vr, n);
    PyObject* r = vrs ? PyObject_CallMethod(inst->slave, method, "(O)", vrs) : NULL;
    Py_XDECREF(vrs);
    if (r == NULL) return NULL;
    PyObject* seq = r;
    if (!PyList_CheckExact(r)) { /* a list (what pythonfmu's slaves return) is used as it is */
        seq = PySequence_List(r);
        Py_DECREF(r);
    }
    if (seq != NULL && PyList_Size(seq) != (Py_ssize_t)n) {
        PyErr_Format(PyExc_ValueError, "%s returned %zd values for %zu value references", method,
                     PyList_Size(seq), n);
        Py_CLEAR(seq);
    }
    return seq;
}

#define GETTER(fname, method, ctype, convert)                                                           \
    EXPORT fmi2Status fname(fmi2Component c, const fmi2ValueReference vr[], size_t n, ctype value[])    \
    {                                                                                                    \
        Instance* inst = c;                                                                              \
        if (n == 0) return OK;                                                                           \
        PyGILState_STATE gil = PyGILState_Ensure();                                                      \
        PyObject* seq = get_values(inst, method, vr, n);                                                 \
        for (size_t i = 0; seq != NULL && i < n && !PyErr_Occurred(); i++) {                             \
            value[i] = (ctype)convert(PyList_GetItem(seq, (Py_ssize_t)i));                               \
        }                                                                                                \
        fmi2Status status = (seq != NULL && !PyErr_Occurred()) ? OK : FATAL;                             \
        Py_XDECREF(seq);                                                                                 \
        drain_log(inst);                                                                                 \
        if (status != OK) status = exception_status(inst, #fname, FATAL);                                \
        PyGILState_Release(gil);                                                                         \
        return status;                                                                                   \
    }

static int as_boolean(PyObject* o)
{
    int t = PyObject_IsTrue(o);
    return t > 0;
}

GETTER(fmi2GetReal, "get_real", fmi2Real, PyFloat_AsDouble)
GETTER(fmi2GetInteger, "get_integer", fmi2Integer, PyLong_AsLong)
GETTER(fmi2GetBoolean, "get_boolean", fmi2Boolean, as_boolean)

EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String value[])
{
    Instance* inst = c;
    if (n == 0) return OK;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject* seq = get_values(inst, "get_string", vr, n);
    PyObject* strings = seq ? PyList_New((Py_ssize_t)n) : NULL;
    if (strings != NULL) {
        for (size_t i = 0; i < n; i++) {
            PyObject* s = PyObject_Str(PyList_GetItem(seq, (Py_ssize_t)i));
            if (s == NULL) break;
            PyList_SetItem(strings, (Py_ssize_t)i, s); /* steals s */
            value[i] = PyUnicode_AsUTF8AndSize(s, NULL);
            if (value[i] == NULL) break;
        }
    }
    fmi2Status status = (strings != NULL && !PyErr_Occurred()) ? OK : FATAL;
    Py_XDECREF(seq);
    if (status == OK) {
        Py_XDECREF(inst->strings);
        inst->strings = strings; /* keeps this call's buffers alive until the next fmi2GetString */
    } else {
        Py_XDECREF(strings);
    }
    drain_log(inst);
    if (status != OK) status = exception_status(inst, "fmi2GetString", FATAL);
    PyGILState_Release(gil);
    return status;
}

typedef PyObject* (*make_value)(const void* values, size_t i);

static PyObject* real_value(const void* v, size_t i) { return PyFloat_FromDouble(((const fmi2Real*)v)[i]); }
static PyObject* integer_value(const void* v, size_t i) { return PyLong_FromLong(((const fmi2Integer*)v)[i]); }
static PyObject* boolean_value(const void* v, size_t i) { return PyBool_FromLong(((const fmi2Boolean*)v)[i]); }
static PyObject* string_value(const void* v, size_t i)
{
    const char* s = ((const fmi2String*)v)[i];
    return PyUnicode_FromString(s ? s : "");
}

static fmi2Status set_values(fmi2Component c, const char* method, const char* where, const fmi2ValueReference vr[],
                             size_t n, const void* values, make_value make)
{
    Instance* inst = c;
    if (n == 0) return OK;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject* vrs = vr_list(vr, n);
    PyObject* list = vrs ? PyList_New((Py_ssize_t)n) : NULL;
    int ok = list != NULL;
    for (size_t i = 0; ok && i < n; i++) {
        PyObject* item = make(values, i);
        if (item == NULL) {
            ok = 0;
        } else {
            PyList_SetItem(list, (Py_ssize_t)i, item); /* steals item */
        }
    }
    PyObject* r = ok ? PyObject_CallMethod(inst->slave, method, "(OO)", vrs, list) : NULL;
    Py_XDECREF(vrs);
    Py_XDECREF(list);
    fmi2Status status = finish(inst, r, where, 0);
    PyGILState_Release(gil);
    return status;
}

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real value[])
{
    return set_values(c, "set_real", "fmi2SetReal", vr, n, value, real_value);
}

EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer value[])
{
    return set_values(c, "set_integer", "fmi2SetInteger", vr, n, value, integer_value);
}

EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean value[])
{
    return set_values(c, "set_boolean", "fmi2SetBoolean", vr, n, value, boolean_value);
}

EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String value[])
{
    return set_values(c, "set_string", "fmi2SetString", vr, n, value, string_value);
}

/* ------------------------------------------------------------------ FMU states */

/* Put `obj` (a new reference, stolen) into the state *state: a new one when NULL, else that one, updated in place
 * (FMI 2.0 §2.1.8). */
static fmi2Status store_state(fmi2FMUstate* state, PyObject* obj)
{
    State* s = *state;
    if (s == NULL) {
        s = calloc(1, sizeof *s);
        if (s == NULL) {
            Py_DECREF(obj);
            return ERROR;
        }
        *state = s;
    }
    Py_XDECREF(s->obj);
    s->obj = obj;
    Py_CLEAR(s->bytes);
    return OK;
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* state)
{
    Instance* inst = c;
    if (state == NULL) return ERROR;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject* obj = PyObject_CallMethod(inst->slave, "_get_fmu_state", NULL);
    drain_log(inst);
    fmi2Status status = OK;
    if (obj == NULL) {
        status = exception_status(inst, "fmi2GetFMUstate", FATAL);
    } else {
        status = store_state(state, obj);
    }
    PyGILState_Release(gil);
    return status;
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state)
{
    Instance* inst = c;
    State* s = state;
    if (s == NULL || s->obj == NULL) return ERROR;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject* r = PyObject_CallMethod(inst->slave, "_set_fmu_state", "(O)", s->obj);
    fmi2Status status = finish(inst, r, "fmi2SetFMUstate", 0);
    PyGILState_Release(gil);
    return status;
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* state)
{
    (void)c;
    if (state == NULL || *state == NULL) return OK;
    State* s = *state;
    PyGILState_STATE gil = PyGILState_Ensure();
    Py_XDECREF(s->obj);
    Py_XDECREF(s->bytes);
    PyGILState_Release(gil);
    free(s);
    *state = NULL;
    return OK;
}

/* The serialisation of `s` (cached in s->bytes until the state changes or is freed); borrowed or NULL. */
static PyObject* state_bytes(Instance* inst, State* s)
{
    if (s->bytes == NULL) {
        PyObject* b = PyObject_CallMethod(inst->cls, "_fmu_state_to_bytes", "(O)", s->obj);
        if (b != NULL && !PyBytes_Check(b)) {
            PyErr_SetString(PyExc_TypeError, "_fmu_state_to_bytes must return bytes");
            Py_CLEAR(b);
        }
        s->bytes = b;
    }
    return s->bytes;
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t* size)
{
    Instance* inst = c;
    State* s = state;
    if (s == NULL || s->obj == NULL || size == NULL) return ERROR;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject* b = state_bytes(inst, s);
    fmi2Status status = OK;
    if (b == NULL) {
        drain_log(inst);
        status = exception_status(inst, "fmi2SerializedFMUstateSize", FATAL);
    } else {
        *size = (size_t)PyBytes_Size(b);
    }
    PyGILState_Release(gil);
    return status;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size)
{
    Instance* inst = c;
    State* s = state;
    if (s == NULL || s->obj == NULL) return ERROR;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject* b = state_bytes(inst, s);
    fmi2Status status = OK;
    if (b == NULL) {
        drain_log(inst);
        status = exception_status(inst, "fmi2SerializeFMUstate", FATAL);
    } else if ((size_t)PyBytes_Size(b) != size) {
        host_log(inst, ERROR, "logStatusError", "fmi2SerializeFMUstate: size differs from fmi2SerializedFMUstateSize");
        status = ERROR;
    } else {
        memcpy(bytes, PyBytes_AsString(b), size);
        Py_CLEAR(s->bytes);
    }
    PyGILState_Release(gil);
    return status;
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate* state)
{
    Instance* inst = c;
    if (state == NULL) return ERROR;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject* data = PyBytes_FromStringAndSize(bytes, (Py_ssize_t)size);
    PyObject* obj = data ? PyObject_CallMethod(inst->cls, "_fmu_state_from_bytes", "(O)", data) : NULL;
    Py_XDECREF(data);
    fmi2Status status = OK;
    if (obj == NULL) {
        drain_log(inst);
        status = exception_status(inst, "fmi2DeSerializeFMUstate", ERROR); /* bad bytes: this call fails only */
    } else {
        status = store_state(state, obj);
    }
    PyGILState_Release(gil);
    return status;
}

/* ------------------------------------------------------------------ not supported, status inquiry */

static fmi2Status unsupported(fmi2Component c, const char* name, fmi2Status status)
{
    Instance* inst = c;
    char message[160];
    snprintf(message, sizeof message, "FMI function not supported: %s", name);
    host_log(inst, status, status == ERROR ? "logStatusError" : "logStatusDiscard", message);
    return status;
}

EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                               const fmi2ValueReference z[], size_t nz, const fmi2Real du[],
                                               fmi2Real dz[])
{
    (void)u, (void)nu, (void)z, (void)nz, (void)du, (void)dz;
    return unsupported(c, "fmi2GetDirectionalDerivative", ERROR);
}

EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                              const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr, (void)n, (void)order, (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives", ERROR);
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                               const fmi2Integer order[], fmi2Real value[])
{
    (void)vr, (void)n, (void)order, (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives", ERROR);
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c) { return unsupported(c, "fmi2CancelStep", ERROR); }

EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status* value)
{
    (void)s, (void)value;
    return unsupported(c, "fmi2GetStatus", ERROR);
}

EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real* value)
{
    Instance* inst = c;
    if (s == LAST_SUCCESSFUL_TIME && value != NULL) {
        *value = inst->last_successful_time;
        return OK;
    }
    return unsupported(c, "fmi2GetRealStatus (only fmi2LastSuccessfulTime)", DISCARD);
}

EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer* value)
{
    (void)s, (void)value;
    return unsupported(c, "fmi2GetIntegerStatus", DISCARD);
}

EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean* value)
{
    if (s == TERMINATED && value != NULL) {
        *value = 0; /* a Python slave never ends the simulation on its own (see fmi2DoStep) */
        return OK;
    }
    return unsupported(c, "fmi2GetBooleanStatus (only fmi2Terminated)", DISCARD);
}

EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String* value)
{
    (void)s, (void)value;
    return unsupported(c, "fmi2GetStringStatus", DISCARD);
}
