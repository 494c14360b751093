"""One FMI 2.0 co-simulation unit over fmpy's ``FMU2Slave``, with raw ctypes calls on cached buffers.

fmpy's list API (``getReal``/``setReal``) builds a ctypes array and a Python list on every call, about
0.2–0.3 µs per scalar (docs/theory/coupling.md §5.6). A :class:`Port` instead keeps one ctypes
value-reference array and one numpy buffer, and :meth:`Unit.get`/:meth:`Unit.set` call ``fmi2GetReal`` /
``fmi2SetReal`` straight on them: the cost is the FMU's own plus ~1 µs per call.

Every status is checked where the call is made: fmi2Discard from ``fmi2DoStep`` becomes
:class:`~rebcosim.master.errors.StepRejected`, or :class:`~rebcosim.master.errors.UnitTerminated` when the unit
says it has ended the simulation (``fmi2Terminated``), any other failure a
:class:`~rebcosim.master.errors.UnitError` naming the unit and the function, with the unit's last error and
warning lines. :meth:`Unit.terminate` ends an instance as the FMI 2.0 state machine allows after any of them.

FMU states: :meth:`Unit.get_state` always asks the FMU for a *fresh* state (``fmi2GetFMUstate`` with a null
handle) and :meth:`Unit.free_state` frees it. A reused handle leaks in pythonfmu (+466 MB over 20 000 reuses,
docs/theory/coupling.md §5.2 pitfall 2), so the master never passes an existing handle back to ``fmi2GetFMUstate``.
"""

from __future__ import annotations

import collections
import ctypes
import itertools
import re
import shutil
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    calloc,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2FMUstate,
    free,
)

from .archive import ArchiveError, binary_problems, check_unpacked_size
from .errors import (
    FMI2_DISCARD,
    FMI2_ERROR,
    FMI2_FATAL,
    FMI2_WARNING,
    AfterFatal,
    ConfigError,
    StepRejected,
    UnitError,
    UnitTerminated,
    status_label,
)
from .strings import StringTable

_C_DOUBLE_P = ctypes.POINTER(ctypes.c_double)
_STRUCTURED = re.compile(r"^(?P<base>.+)\[(?P<index>\d+)\]$")


LOG_KEPT = 200  # log messages kept per unit
#: FMI types a port (a connection's side) can carry; a String travels as its code in a StringTable (strings.py)
PORT_TYPES = ("Real", "Integer", "Enumeration", "Boolean", "String")


#: each unit's log sink by the componentEnvironment its FMU passes back to the logger
_LOG_SINKS: weakref.WeakValueDictionary = weakref.WeakValueDictionary()
_ENVIRONMENTS = itertools.count(1)


def _dispatch_log(environment, instance_name, status, category, message) -> None:
    unit = _LOG_SINKS.get(environment or 0)
    if unit is not None:
        unit._on_log(environment, instance_name, status, category, message)


#: the one logger of the process. fmpy's printf proxy (addLoggerProxy) keeps a single Python logger, the last it
#: was given, for every instance, so each unit's messages are told apart by the componentEnvironment it was
#: instantiated with (FMI 2.0 §2.1.5: the FMU passes it back unchanged), never by which logger was registered last
_LOGGER = fmi2CallbackLoggerTYPE(_dispatch_log)


def _logging_callbacks(unit) -> fmi2CallbackFunctions:
    """fmi2CallbackFunctions whose logger hands each message, formatted (fmpy's printf proxy), to
    ``unit._on_log``."""
    environment = next(_ENVIRONMENTS)
    _LOG_SINKS[environment] = unit
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = _LOGGER
    callbacks.componentEnvironment = environment
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    try:
        from fmpy.logging import addLoggerProxy

        addLoggerProxy(ctypes.byref(callbacks))  # formats the C varargs before the Python sink sees them
    except Exception:  # noqa: BLE001 — without the proxy the sink gets the unformatted text
        pass
    return callbacks


def _said(messages: list[str]) -> str:
    """What a unit logged, for an error message: '; the unit said: …' (the last three messages)."""
    return f"; the unit said: {' | '.join(messages[-3:])}" if messages else ""


def _fmi_type(kind: str) -> str:
    """The type in the name of the FMI 2.0 function that moves a variable: enumerations move as Integer.

    >>> _fmi_type("Enumeration"), _fmi_type("Real")
    ('Integer', 'Real')
    """
    return "Integer" if kind == "Enumeration" else kind


@dataclass
class Port:
    """A vector of variables of one FMI type of one unit, moved with one FMI call.

    ``names`` are the variable names, ``vrs`` the ctypes value-reference array, ``buffer`` the numpy array
    (float64, C-contiguous) that :meth:`Unit.get` fills and :meth:`Unit.set` sends: the values themselves for
    Real, Integer, Enumeration and Boolean variables (every fmi2Integer is exact in a double), the codes of
    the texts in ``strings`` for String variables.
    """

    names: tuple[str, ...]
    vrs: ctypes.Array
    buffer: np.ndarray
    pointer: object = field(repr=False)
    size: int = 0  # number of variables (set by Unit.port)
    kind: str = "Real"  # FMI type: Real, or Integer / Enumeration / Boolean / String moved through ``typed``
    #: fmi2Integer / fmi2Boolean / fmi2String values of a non-Real port
    typed: ctypes.Array | None = field(default=None, repr=False)
    strings: StringTable | None = field(default=None, repr=False)  # a String port's codes


def split_structured(name: str) -> tuple[str, int] | None:
    """``(base, index)`` of a structured name ``base[index]`` (FMI 2.0 §2.2.9, 1-based), None for a plain name: the
    master's one reading of ``F[1] … F[N]``.

    >>> split_structured("Fx[12]"), split_structured("torque")
    (('Fx', 12), None)
    """
    match = _STRUCTURED.match(name)
    return (match["base"], int(match["index"])) if match else None


def group_structured(names: list[str]) -> dict[str, list[str]]:
    """Group structured names ``F[1] … F[N]`` under their base name, in index order; scalars stay alone.

    >>> group_structured(["x", "F[2]", "F[1]", "E"])
    {'x': ['x'], 'F': ['F[1]', 'F[2]'], 'E': ['E']}
    """
    groups: dict[str, list[tuple[int, str]]] = {}
    for name in names:
        key, index = split_structured(name) or (name, 0)
        groups.setdefault(key, []).append((index, name))
    return {key: [n for _, n in sorted(items)] for key, items in groups.items()}


def free_instance(fmu: FMU2Slave) -> None:
    """``fmi2FreeInstance`` of an fmpy ``FMU2Slave``, leaving its shared library loaded.

    fmpy's ``FMU2Slave.freeInstance`` also unloads the binary (``dlclose``). A pythonfmu binary runs its slave in
    this interpreter, and Python objects that the slave created can outlive the instance until a later garbage
    collection; with the library unmapped, collecting them can crash the process in whatever code runs then
    (CI once died with "Fatal Python error: Segmentation fault … Garbage-collecting" inside an unrelated test).
    ctypes never unloads a library on its own, so the binary stays mapped until the process exits: one mapping
    per extracted FMU, small beside the model's memory.
    """
    fmu.fmi2FreeInstance(fmu.component)


class Unit:
    """One FMU instance.

    Parameters
    ----------
    name : str — instance name, used in every error message.
    fmu_path : str | Path — the .fmu file (FMI 2.0, co-simulation).
    parameters : dict — start values to set before initialisation, by variable name (float, int, bool, str).
    """

    def __init__(self, name: str, fmu_path: str | Path, parameters: dict | None = None):
        self.name = name
        self.fmu_path = Path(fmu_path)
        if not self.fmu_path.is_file():
            raise ConfigError(f"unit {name!r}: FMU file {str(self.fmu_path)!r} does not exist")
        try:  # before anything of it is read or extracted
            check_unpacked_size(self.fmu_path)
        except ArchiveError as exc:
            raise ConfigError(f"unit {name!r}: {exc}") from None
        self.model_description = read_model_description(str(self.fmu_path))
        if self.model_description.fmiVersion != "2.0" or self.model_description.coSimulation is None:
            raise ConfigError(f"unit {name!r}: {self.fmu_path.name} is not an FMI 2.0 co-simulation FMU")
        bad = binary_problems(self.fmu_path, self.model_description.coSimulation.modelIdentifier)
        if bad:
            raise ConfigError(f"unit {name!r}: {self.fmu_path.name}: " + "; ".join(bad))
        self.variables = {v.name: v for v in self.model_description.modelVariables}
        self.parameters = dict(parameters or {})
        for key in self.parameters:
            if key not in self.variables:
                raise ConfigError(f"unit {name!r}: parameter {key!r} is not a variable of {self.fmu_path.name}")
        self.elapsed = 0.0  # wall time spent inside this unit's FMI calls [s]
        self._unzip_dir: str | None = None
        self._fatal = False  # after fmi2Fatal the instance may not be called again (FMI 2.0 §2.1.3)
        self._fatal_reason = ""
        self._initialized = False  # fmi2ExitInitializationMode returned: fmi2Terminate is allowed (§2.1.6)
        self._errored = False  # a call returned fmi2Error: only fmi2SetFMUstate or fmi2FreeInstance may follow
        self._fmu: FMU2Slave | None = None
        self._c = None
        #: the unit's newest log messages, (FMI status, category, text): what it said when a call failed
        self.log_messages: collections.deque = collections.deque(maxlen=LOG_KEPT)
        self._logged = 0  # messages received so far
        self._callbacks = _logging_callbacks(self)
        self.log_path: Path | None = None  # where every message goes, one line each (:meth:`keep_log`)
        self._log_file = None
        self._log_append = False

    # -- description ------------------------------------------------------------------------------------
    @property
    def capabilities(self):
        """fmpy's CoSimulation element (``canGetAndSetFMUstate``, ``canSerializeFMUstate`` …)."""
        return self.model_description.coSimulation

    def has_variable(self, name: str) -> bool:
        return name in self.variables

    def names_by_causality(self, causality: str) -> list[str]:
        """Names of the real variables with this causality ("input", "output", "parameter" …)."""
        return [v.name for v in self.model_description.modelVariables if v.causality == causality and v.type == "Real"]

    def feedthrough(self) -> dict[str, set[str]]:
        """For each output: the names of the inputs it depends on directly (FMI 2.0 ModelStructure).

        An output without a ``dependencies`` attribute depends on every input (FMI 2.0 spec §2.2.8).
        """
        inputs = {v.name for v in self.model_description.modelVariables if v.causality == "input"}
        result = {}
        for unknown in self.model_description.outputs:
            deps = unknown.dependencies
            if deps is None:  # absent attribute (fmpy reads "" as an empty list)
                result[unknown.variable.name] = set(inputs)
            else:
                result[unknown.variable.name] = {d.name for d in deps if d.name in inputs}
        return result

    def port(self, names: list[str] | tuple[str, ...], strings: StringTable | None = None) -> Port:
        """A :class:`Port` over these variables (in this order), all of one FMI type. An Integer, Enumeration or
        Boolean port's values sit in its float64 buffer exactly (every fmi2Integer is a double; :meth:`set`
        sends non-zero as true for a Boolean); a String port's buffer holds the codes of its texts in
        ``strings`` (required for String variables: the table its connection's other side shares)."""
        names = tuple(names)
        refs, kinds = [], set()
        for var_name in names:
            var = self.variables.get(var_name)
            if var is None:
                raise ConfigError(f"unit {self.name!r} has no variable {var_name!r}")
            if var.type not in PORT_TYPES:
                raise ConfigError(
                    f"unit {self.name!r}: variable {var_name!r} is {var.type}; ports (connections) carry "
                    f"{', '.join(PORT_TYPES)} variables"
                )
            refs.append(var.valueReference)
            kinds.add(var.type)
        if len(kinds) > 1:
            raise ConfigError(f"unit {self.name!r}: a port's variables must be of one FMI type, got {sorted(kinds)}")
        kind = kinds.pop() if kinds else "Real"
        if kind == "String" and strings is None:
            raise ConfigError(f"unit {self.name!r}: a String port ({names[0]}…) needs the coupling's StringTable")
        buffer = np.zeros(len(names))
        vrs = (ctypes.c_uint * len(names))(*refs)
        c_type = {"Real": None, "String": ctypes.c_char_p}.get(kind, ctypes.c_int)  # fmi2Integer, fmi2Boolean: int
        typed = None if c_type is None else (c_type * len(names))()
        pointer = buffer.ctypes.data_as(_C_DOUBLE_P)
        return Port(names, vrs, buffer, pointer, len(names), kind, typed, strings if kind == "String" else None)

    # -- life cycle -------------------------------------------------------------------------------------
    def instantiate(self, t0: float, t_stop: float | None = None, exit_initialization: bool = True) -> None:
        """Instantiate, set the parameters, ``fmi2SetupExperiment(t0, t_stop)`` and enter initialisation.

        With ``exit_initialization=False`` the unit stays in initialisation mode, so the master can set
        initial inputs first; call :meth:`exit_initialization` then.
        """
        md = self.model_description
        self._open_log()
        self._unzip_dir = extract(str(self.fmu_path))
        fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=self._unzip_dir,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=self.name,
        )
        mark = self._logged
        try:
            fmu.instantiate(callbacks=self._callbacks, loggingOn=True)  # every category (FMI 2.0 §2.1.5)
        except Exception:  # fmpy raises a bare Exception when fmi2Instantiate returns NULL
            fmu.component = None
        if not fmu.component:  # nothing was created: nothing to terminate or free
            said = _said(self.messages_since(mark)).lstrip("; ")
            raise UnitError(self.name, "fmi2Instantiate", FMI2_ERROR, said, returned="NULL")
        self._fmu = fmu
        self._c = self._fmu.component
        fn = self._fmu._functions
        self._get_real = fn["fmi2GetReal"]
        self._set_real = fn["fmi2SetReal"]
        self._get_typed = {k: fn[f"fmi2Get{_fmi_type(k)}"] for k in PORT_TYPES[1:]}
        self._set_typed = {k: fn[f"fmi2Set{_fmi_type(k)}"] for k in PORT_TYPES[1:]}
        self._do_step = fn["fmi2DoStep"]
        for key, value in self.parameters.items():
            self.set_value(key, value)
        self._wrap(lambda: self._fmu.setupExperiment(startTime=t0, stopTime=t_stop), "fmi2SetupExperiment")
        self._wrap(self._fmu.enterInitializationMode, "fmi2EnterInitializationMode")
        if exit_initialization:
            self.exit_initialization()

    def exit_initialization(self) -> None:
        self._wrap(self._fmu.exitInitializationMode, "fmi2ExitInitializationMode")
        self._initialized = True

    def set_value(self, name: str, value) -> None:
        """Set one variable of any type by name (parameters, start values); not for the time loop."""
        var = self.variables.get(name)
        if var is None:
            raise ConfigError(f"unit {self.name!r} has no variable {name!r}")
        setter = {
            "Real": self._fmu.setReal,
            "Integer": self._fmu.setInteger,
            "Enumeration": self._fmu.setInteger,
            "Boolean": self._fmu.setBoolean,
            "String": self._fmu.setString,
        }[var.type]
        cast = {"Real": float, "Integer": int, "Enumeration": int, "Boolean": bool, "String": str}[var.type]
        try:
            value = cast(value)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"unit {self.name!r}: {name} = {value!r} is not a {var.type}") from exc
        self._wrap(lambda: setter([var.valueReference], [value]), f"fmi2Set{_fmi_type(var.type)}({name})")

    def get_value(self, name: str):
        """Read one variable of any type by name (slow path, for tests and set-up)."""
        return self.get_values(self.variables[name].type, [name])[0]

    def get_values(self, kind: str, names: list[str]) -> list:
        """Read variables of one FMI type by name with one ``fmi2Get<type>`` call (the recorder's non-Real rows)."""
        getter = {
            "Real": self._fmu.getReal,
            "Integer": self._fmu.getInteger,
            "Enumeration": self._fmu.getInteger,
            "Boolean": self._fmu.getBoolean,
            "String": self._fmu.getString,
        }[kind]
        refs = [self.variables[n].valueReference for n in names]
        which = names[0] + ("…" if len(names) > 1 else "")
        values = self._wrap(lambda: getter(refs), f"fmi2Get{_fmi_type(kind)}({which})")
        return [v.decode("utf-8", "replace") if isinstance(v, bytes) else v for v in values]

    def terminate(self) -> None:
        """End the instance as the FMI 2.0 state machine allows (§2.1.6) and remove the extracted FMU.

        ``fmi2Terminate`` only when initialisation completed and no call has failed since (after fmi2Error only
        ``fmi2FreeInstance`` may follow), then ``fmi2FreeInstance`` for every instance that was created; after
        fmi2Fatal nothing more is called. The extracted folder is removed on every path.
        """
        fmu, self._fmu, self._c = self._fmu, None, None
        try:
            if fmu is not None and not self._fatal:
                try:
                    if self._initialized and not self._errored:
                        self._wrap(fmu.terminate, "fmi2Terminate")
                finally:
                    free_instance(fmu)
        finally:
            self._initialized = self._errored = False
            if self._log_file is not None:
                self._log_file.close()
                self._log_file = None
            if self._unzip_dir is not None:
                shutil.rmtree(self._unzip_dir, ignore_errors=True)
                self._unzip_dir = None

    # -- the time loop ----------------------------------------------------------------------------------
    def get(self, port: Port) -> np.ndarray:
        """Read the port into ``port.buffer`` and return that buffer (overwritten by the next call)."""
        if port.typed is not None:
            return self._get_typed_port(port)
        clock = time.perf_counter
        t, mark = clock(), self._logged
        status = self._get_real(self._c, port.vrs, port.size, port.pointer)
        self.elapsed += clock() - t
        if status > FMI2_WARNING:
            raise self._failed("fmi2GetReal", status, mark, f"port {port.names[0]}…")
        return port.buffer

    def _get_typed_port(self, port: Port) -> np.ndarray:
        self._typed_call("Get", port)
        if port.strings is not None:  # the FMU's texts (bytes, copied by ctypes) to their codes
            port.buffer[...] = [port.strings.code(text) for text in port.typed]
        else:
            port.buffer[...] = port.typed
        return port.buffer

    def _set_typed_port(self, port: Port) -> None:
        if port.strings is not None:
            port.typed[:] = [port.strings.text(code) for code in port.buffer]
        else:  # the values are integers already (discrete values are never interpolated: schemes.py)
            values = port.buffer != 0 if port.kind == "Boolean" else port.buffer
            port.typed[:] = values.astype(np.int32).tolist()
        self._typed_call("Set", port)

    def _typed_call(self, verb: str, port: Port) -> None:
        """``fmi2<verb>Integer`` / ``Boolean`` / ``String`` of a non-Real port on its ``typed`` array."""
        call = (self._get_typed if verb == "Get" else self._set_typed)[port.kind]
        t, mark = time.perf_counter(), self._logged
        status = call(self._c, port.vrs, port.size, port.typed)
        self.elapsed += time.perf_counter() - t
        if status > FMI2_WARNING:
            raise self._failed(f"fmi2{verb}{_fmi_type(port.kind)}", status, mark, f"port {port.names[0]}…")

    def set(self, port: Port, values: np.ndarray | None = None) -> None:
        """Send ``values`` (or the port's buffer as it is, when None) to the port's variables."""
        if values is not None and values is not port.buffer:
            port.buffer[...] = values
        if port.typed is not None:
            return self._set_typed_port(port)
        t, mark = time.perf_counter(), self._logged
        status = self._set_real(self._c, port.vrs, port.size, port.pointer)
        self.elapsed += time.perf_counter() - t
        if status > FMI2_WARNING:
            raise self._failed("fmi2SetReal", status, mark, f"port {port.names[0]}…")

    def step(self, t: float, H: float) -> None:
        """``fmi2DoStep(t, H)``; fmi2Discard raises StepRejected, other failures UnitError (with what the unit
        logged during the call)."""
        start = time.perf_counter()
        mark = self._logged
        status = self._do_step(self._c, ctypes.c_double(t), ctypes.c_double(H), 0)
        self.elapsed += time.perf_counter() - start
        if status > FMI2_WARNING:
            self._note(status)
            said = self.messages_since(mark)
            if status == FMI2_DISCARD:
                t_last = self._terminated_at(t)
                if t_last is not None:
                    raise UnitTerminated(self.name, t, H, t_last, said)
                raise StepRejected(self.name, t, H, said)
            raise UnitError(self.name, "fmi2DoStep", status, f"at t = {t!r} s, H = {H!r} s" + _said(said))

    def _terminated_at(self, t: float) -> float | None:
        """After a discarded step from ``t``: the unit's fmi2LastSuccessfulTime [s] when it says it has ended the
        simulation (``fmi2GetBooleanStatus(fmi2Terminated)``, FMI 2.0 §4.2.3; ``t`` when it gives no such time),
        else None."""
        from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated

        try:
            if not self._fmu.getBooleanStatus(fmi2Terminated):
                return None
        except Exception:  # noqa: BLE001 — a unit that cannot tell has not ended the simulation
            return None
        try:
            return float(self._fmu.getRealStatus(fmi2LastSuccessfulTime))
        except Exception:  # noqa: BLE001 — no last time given: nothing after the step's start counts
            return t

    # -- log --------------------------------------------------------------------------------------------
    def keep_log(self, path: str | Path, append: bool = False) -> None:
        """Write every message the unit logs to ``path`` from :meth:`instantiate` on, one line each:
        ``<status> [<category>] <message>``, with the categories as the FMU gives them (and declares them, in
        the file's first line). ``append``: after what is there (a resumed run), else a new file."""
        self.log_path, self._log_append = Path(path), append

    def _open_log(self) -> None:
        if self.log_path is None or self._log_file is not None:
            return
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log_file = open(self.log_path, "a" if self._log_append else "w", encoding="utf-8", buffering=1)
        declared = ", ".join(c.name for c in self.model_description.logCategories) or "none"
        self._log_file.write(f"# unit {self.name!r} ({self.fmu_path.name}); log categories declared: {declared}\n")

    def _on_log(self, component, instance_name, status, category, message) -> None:
        def text(value):
            return value.decode("utf-8", "replace") if isinstance(value, bytes) else str(value or "")

        entry = (int(status), text(category), text(message))
        self.log_messages.append(entry)
        self._logged += 1
        if self._log_file is not None:
            try:
                self._log_file.write(f"{status_label(entry[0])} [{entry[1]}] {entry[2]}\n")
            except OSError:  # a full disk: the recorder reports it; the messages stay in log_messages
                self._log_file = None

    def messages_since(self, mark: int, min_status: int = FMI2_WARNING) -> list[str]:
        """The texts of the messages (of at least ``min_status``) logged after the ``mark``-th one, oldest first."""
        new = min(self._logged - mark, len(self.log_messages))
        recent = list(self.log_messages)[len(self.log_messages) - new :] if new > 0 else []
        return [message for status, _, message in recent if status >= min_status]

    # -- FMU states -------------------------------------------------------------------------------------
    def _require(self, flag: str) -> None:
        if not getattr(self.capabilities, flag):
            raise ConfigError(f"unit {self.name!r}: the FMU does not declare {flag}; rollback/checkpoints need it")

    def get_state(self) -> fmi2FMUstate:
        """A fresh FMU state (never an existing handle: pythonfmu leaks on reuse, docs/theory/coupling.md §5.2)."""
        self._refuse_after_fatal("fmi2GetFMUstate")
        start, mark = time.perf_counter(), self._logged
        state = fmi2FMUstate()
        status = self._fmu._functions["fmi2GetFMUstate"](self._c, ctypes.byref(state))
        self.elapsed += time.perf_counter() - start
        if status > FMI2_WARNING:
            self._require("canGetAndSetFMUstate")
            raise self._failed("fmi2GetFMUstate", status, mark)
        return state

    def set_state(self, state: fmi2FMUstate) -> None:
        self._refuse_after_fatal("fmi2SetFMUstate")
        start, mark = time.perf_counter(), self._logged
        status = self._fmu._functions["fmi2SetFMUstate"](self._c, state)
        self.elapsed += time.perf_counter() - start
        if status > FMI2_WARNING:
            raise self._failed("fmi2SetFMUstate", status, mark)
        self._errored = False  # a restored state leaves the error behind (FMI 2.0 §2.1.3)

    def free_state(self, state: fmi2FMUstate) -> None:
        """``fmi2FreeFMUstate``; nothing after fmi2Fatal (the state goes with the instance, never freed)."""
        if self._fatal:
            return
        start, mark = time.perf_counter(), self._logged
        status = self._fmu._functions["fmi2FreeFMUstate"](self._c, ctypes.byref(state))
        self.elapsed += time.perf_counter() - start
        if status > FMI2_WARNING:
            raise self._failed("fmi2FreeFMUstate", status, mark)

    def serialize_state(self, state: fmi2FMUstate) -> bytes:
        self._require("canSerializeFMUstate")
        return self._wrap(lambda: self._fmu.serializeFMUstate(state), "fmi2SerializeFMUstate")

    def deserialize_state(self, data: bytes) -> fmi2FMUstate:
        self._require("canSerializeFMUstate")
        return self._wrap(lambda: self._fmu.deSerializeFMUstate(data), "fmi2DeSerializeFMUstate")

    # -- helpers ----------------------------------------------------------------------------------------
    def _wrap(self, call, function: str):
        """Run an fmpy call and turn its FMICallException into a UnitError naming this unit."""
        from fmpy.fmi1 import FMICallException

        self._refuse_after_fatal(function)
        mark = self._logged
        try:
            return call()
        except FMICallException as exc:
            self._note(exc.status)
            raise UnitError(self.name, function, exc.status, _said(self.messages_since(mark)).lstrip("; ")) from exc

    def _note(self, status: int) -> None:
        """Remember a failed call's status for :meth:`terminate` (what the state machine still allows)."""
        if status == FMI2_FATAL and not self._fatal:
            self._stop_calls("it returned fmi2Fatal before")
        self._errored = self._errored or status == FMI2_ERROR

    def _failed(self, function: str, status: int, mark: int, detail: str = "") -> UnitError:
        """The UnitError of a failed call, with what the unit logged since the ``mark``-th message."""
        self._note(status)
        said = _said(self.messages_since(mark))
        return UnitError(self.name, function, status, detail + said if detail else said.lstrip("; "))

    # -- after fmi2Fatal --------------------------------------------------------------------------------
    @property
    def fatal(self) -> bool:
        """No FMI function may be called on this instance any more (fmi2Fatal, here or in an instance of the same
        FMU: FMI 2.0 §2.1.3); :meth:`terminate` leaves it as it is."""
        return self._fatal

    def fatal_elsewhere(self, other: str) -> None:
        """Unit ``other``, an instance of the same FMU (its GUID), returned fmi2Fatal: "the model computations are
        irreparably corrupted for all FMU instances … It is not possible to call any other function for any of
        the FMU instances" (FMI 2.0 §2.1.3). Whatever the instances share (a tool-coupling FMU's one running tool,
        files, memory) may be broken: this one is not called again either."""
        if not self._fatal:
            self._stop_calls(f"unit {other!r}, an instance of the same FMU, returned fmi2Fatal")

    def _stop_calls(self, reason: str) -> None:
        """From now on every FMI call of this unit raises :class:`AfterFatal` instead of reaching the FMU (the
        time loop's ctypes functions are swapped, so its calls cost nothing more)."""
        self._fatal, self._fatal_reason = True, reason

        def refuse(function):
            def call(*args):
                raise AfterFatal(self.name, function, reason)

            return call

        self._get_real, self._set_real = refuse("fmi2GetReal"), refuse("fmi2SetReal")
        self._do_step = refuse("fmi2DoStep")
        self._get_typed = {k: refuse(f"fmi2Get{_fmi_type(k)}") for k in PORT_TYPES[1:]}
        self._set_typed = {k: refuse(f"fmi2Set{_fmi_type(k)}") for k in PORT_TYPES[1:]}

    def _refuse_after_fatal(self, function: str) -> None:
        if self._fatal:
            raise AfterFatal(self.name, function, self._fatal_reason)

    def __repr__(self) -> str:
        return f"Unit({self.name!r}, {self.fmu_path.name!r})"
