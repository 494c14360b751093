"""A small fmpy host for one FMU instance, with vector ports by name (tests, benchmarks, README examples).

The master's :class:`rebcosim.master.units.Unit` is the production path; this class is the plain
reference: fmpy ``FMU2Slave`` plus, per vector port, a cached ctypes value-reference array and a numpy
buffer (the same fast path), and every FMI log message kept in ``messages``. Structured names ``F[1] … F[N]``
are grouped into ports by :func:`.units.group_structured`.
"""

from __future__ import annotations

import ctypes
import shutil
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2FMUstate

from .units import free_instance, group_structured

_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


class FmuInstance:
    """One instance of an FMI 2.0 co-simulation FMU.

    path : str | Path — the .fmu file
    name : str — instance name
    parameters : dict — variable name → start value, set before initialisation
    unzip_dir : str | None — an extracted copy to reuse (default: extract a fresh one)
    """

    def __init__(self, path, name: str = "unit", parameters: dict | None = None, unzip_dir: str | None = None):
        self.path = Path(path)
        self.md = read_model_description(str(self.path))
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.ports = group_structured([v.name for v in self.md.modelVariables if v.type == "Real"])
        self.messages: list[tuple[int, str, str]] = []  # (status, category, message)
        self._own_dir = unzip_dir is None
        self.unzip_dir = unzip_dir or extract(str(self.path))
        self.fmu = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=self.unzip_dir,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self._logger = fmi2CallbackLoggerTYPE(self._log)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = self._logger
        callbacks.allocateMemory = defaultCallbacks.allocateMemory
        callbacks.freeMemory = defaultCallbacks.freeMemory
        self._callbacks = callbacks
        self.fmu.instantiate(loggingOn=True, callbacks=callbacks)
        self._raw = self.fmu._functions  # the ctypes functions: status codes, no exceptions
        self._cache: dict[str, tuple] = {}
        for key, value in (parameters or {}).items():
            self.set_value(key, value)
        self.t = 0.0

    def _log(self, env, instance, status, category, message):
        self.messages.append((int(status), (category or b"").decode(), (message or b"").decode()))

    # ------------------------------------------------------------------ life cycle
    def initialize(self, t0: float = 0.0, t_stop: float | None = None, inputs: dict | None = None) -> None:
        """setupExperiment, enter initialisation, set ``inputs`` (port → values), exit initialisation."""
        self.fmu.setupExperiment(startTime=t0, stopTime=t_stop)
        self.fmu.enterInitializationMode()
        for port, values in (inputs or {}).items():
            self.set(port, values)
        status = self._raw["fmi2ExitInitializationMode"](self.fmu.component)
        if status > 1:
            errors = "; ".join(msg for level, _, msg in self.messages if level >= 3)
            raise RuntimeError(f"{self.path.name}: fmi2ExitInitializationMode returned status {status}: {errors}")
        self.t = t0

    def step(self, h: float) -> int:
        """``fmi2DoStep(t, h)``; returns the FMI status (0 ok, 2 discard); advances ``t`` only when accepted."""
        status = self._raw["fmi2DoStep"](self.fmu.component, ctypes.c_double(self.t), ctypes.c_double(h), 0)
        if status == 0:
            self.t += h
        return int(status)

    def close(self) -> None:
        """Terminate, free the instance and delete the extracted copy this object made."""
        try:
            self.fmu.terminate()
        finally:
            free_instance(self.fmu)  # keeps the binary loaded (.units.free_instance)
            if self._own_dir:
                shutil.rmtree(self.unzip_dir, ignore_errors=True)

    # ------------------------------------------------------------------ values
    def _port(self, port: str):
        if port not in self._cache:
            names = self.ports[port]
            vrs = (ctypes.c_uint * len(names))(*(self.variables[n].valueReference for n in names))
            buffer = np.zeros(len(names))
            self._cache[port] = (vrs, buffer, buffer.ctypes.data_as(_DOUBLE_P))
        return self._cache[port]

    def get(self, port: str) -> np.ndarray:
        """A copy of the values of a real port (``"Fz"`` → Fz[1] … Fz[N]; scalars by their name)."""
        vrs, buffer, pointer = self._port(port)
        status = self._raw["fmi2GetReal"](self.fmu.component, vrs, len(buffer), pointer)
        if status > 1:
            raise RuntimeError(f"fmi2GetReal({port}) returned status {status}")
        return buffer.copy()

    def set(self, port: str, values) -> None:
        """Set a real port from ``values`` (broadcast to its size)."""
        vrs, buffer, pointer = self._port(port)
        buffer[:] = values
        status = self._raw["fmi2SetReal"](self.fmu.component, vrs, len(buffer), pointer)
        if status > 1:
            raise RuntimeError(f"fmi2SetReal({port}) returned status {status}")

    def _vector(self, names):
        key = tuple(names)
        if key not in self._cache:
            vrs = (ctypes.c_uint * len(key))(*(self.variables[n].valueReference for n in key))
            buffer = np.zeros(len(key))
            self._cache[key] = (vrs, buffer, buffer.ctypes.data_as(_DOUBLE_P))
        return self._cache[key]

    def get_many(self, names) -> np.ndarray:
        """A copy of the values of the real variables ``names`` (one fmi2GetReal)."""
        vrs, buffer, pointer = self._vector(names)
        status = self._raw["fmi2GetReal"](self.fmu.component, vrs, len(buffer), pointer)
        if status > 1:
            raise RuntimeError(f"fmi2GetReal({names[0]}…) returned status {status}")
        return buffer.copy()

    def set_many(self, names, values) -> None:
        """Set the real variables ``names`` (one fmi2SetReal)."""
        vrs, buffer, pointer = self._vector(names)
        buffer[:] = values
        status = self._raw["fmi2SetReal"](self.fmu.component, vrs, len(buffer), pointer)
        if status > 1:
            raise RuntimeError(f"fmi2SetReal({names[0]}…) returned status {status}")

    def set_value(self, name: str, value) -> None:
        """Set one variable of any type by name."""
        var = self.variables[name]
        vr = [var.valueReference]
        if var.type == "Real":
            self.fmu.setReal(vr, [float(value)])
        elif var.type == "Integer":
            self.fmu.setInteger(vr, [int(value)])
        elif var.type == "Boolean":
            self.fmu.setBoolean(vr, [bool(value)])
        else:
            self.fmu.setString(vr, [str(value)])

    def outputs(self) -> dict[str, np.ndarray]:
        """Every real output port by name."""
        names = {v.name for v in self.md.modelVariables if v.causality == "output" and v.type == "Real"}
        return {port: self.get(port) for port, members in self.ports.items() if members[0] in names}

    # ------------------------------------------------------------------ state
    def get_state(self) -> fmi2FMUstate:
        """A fresh FMU state handle (free it with :meth:`free_state`; never reuse one, docs/theory/coupling.md §5.2)."""
        return self.fmu.getFMUstate()

    def set_state(self, state) -> None:
        self.fmu.setFMUstate(state)

    def free_state(self, state) -> None:
        self.fmu.freeFMUstate(state)

    def serialize(self) -> bytes:
        """The current state as bytes (get, serialise, free)."""
        state = self.fmu.getFMUstate()
        try:
            return bytes(self.fmu.serializeFMUstate(state))
        finally:
            self.fmu.freeFMUstate(state)

    def deserialize(self, data: bytes) -> None:
        """Restore the state from :meth:`serialize` bytes."""
        state = self.fmu.deSerializeFMUstate(data)
        try:
            self.fmu.setFMUstate(state)
        finally:
            self.fmu.freeFMUstate(state)
