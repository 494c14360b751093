"""Vector ports and the FMI plumbing shared by the two pythonfmu slaves (docs/design.md §6).

This module is bundled into each FMU under the FMU's own package name, so it imports nothing from
``rebcosim`` (relative imports and third-party packages only).

What it fixes in pythonfmu 0.7 (docs/theory/coupling.md §5):

- **Vectors.** A port of N reals is registered as N scalars with structured names ``F[1]`` … ``F[N]``
  (1-based), contiguous value references and explicit getters/setters (pythonfmu's default getter does
  ``getattr(self, "F[1]")``, which fails).
- **Speed.** Every Real variable lives in one float64 array indexed by its value reference; ``get_real``
  and ``set_real`` are one fancy-indexing operation (the C++ side needs a ``list`` back).
- **Feedthrough.** Outputs that depend on inputs are computed lazily: setting any real marks the slave
  dirty and the next ``get_real`` calls :meth:`VectorSlave.refresh_outputs` first, so a master that sets θ
  and then reads F sees F(θ) of this instant, not of the last step.
- **State.** :meth:`VectorSlave._get_fmu_state` returns copies of the whole internal state (the store and
  the model's arrays); serialisation is npz (no pickle, no JSON: JSON cannot hold arrays).
- **pythonfmu's binary.** On linux64 the FMU's model binary is rebcosim's own FMI wrapper
  (``fmus/fmi2_python.c``, :mod:`.shim`), which passes ``rebcosim_wrapper=2`` to the constructor (kept as
  :attr:`VectorSlave.wrapper`). Under pythonfmu 0.7's binary instead (other platforms, an FMU built without a C
  compiler) the slave balances that binary's reference faults: findClass releases a borrowed reference to the
  entry module's globals on every instantiation (:class:`VectorSlave` adds one, or the third instance in a
  process crashes), and after a Python exception the instance, its class and its log queue are released twice
  (:meth:`VectorSlave.fail` keeps them referenced).
- **Errors.** Every Python exception ends the FMI call with fmi2Fatal, except a user error (an invalid
  parameter) in an initialisation call: :meth:`VectorSlave.fail` logs the message with status error and tells
  the wrapper (:func:`report_user_error`), which then returns fmi2Error.
"""

from __future__ import annotations

import ctypes
import io
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

#: ``Py_IncRef`` through a private prototype (``ctypes.pythonapi.Py_IncRef.argtypes`` is shared by every user).
_PY_INCREF = ctypes.PYFUNCTYPE(None, ctypes.py_object)(("Py_IncRef", ctypes.pythonapi))


def hold_forever(obj) -> None:
    """Add one reference to ``obj`` that nothing ever releases, to balance one that pythonfmu releases too often.

    A Python container (a module-level list) would not do: the interpreter clears module namespaces at exit, the
    list would give its references back, and the over-released object would be freed while its owner still
    points to it; the garbage collector then crashes the process at exit (exit status 139).
    """
    _PY_INCREF(obj)


STATE_FORMAT = 1  # version of the serialised-state layout written by :func:`state_to_bytes`


def structured_names(base: str, size: int) -> list[str]:
    """The FMI structured names ``base[1] … base[size]`` of a vector port (FMI 2.0 §2.2.9, 1-based): the slaves' one
    spelling of them.

    >>> structured_names("theta", 3)
    ['theta[1]', 'theta[2]', 'theta[3]']
    """
    return [f"{base}[{k}]" for k in range(1, size + 1)]


@dataclass(frozen=True)
class Parameter:
    """One FMU parameter: its FMI type, default, SI unit and meaning.

    name : str — FMI variable name
    kind : str — "real", "integer", "boolean" or "string"
    default : float | int | bool | str — start value written to modelDescription.xml
    unit : str — SI unit, repeated in the description ("-" when dimensionless)
    description : str — what it sets
    choices : tuple[str, ...] — allowed values of a string parameter (empty: any)
    domain : str — "any", "positive" or "nonnegative": range of a real or integer parameter (reals must be finite)
    """

    name: str
    kind: str
    default: float | int | bool | str
    unit: str
    description: str
    choices: tuple[str, ...] = ()
    domain: str = "any"

    def coerce(self, value):
        """Convert ``value`` to this parameter's Python type; ``ValueError`` naming the parameter if it can't."""
        try:
            if self.kind == "real":
                out = float(value)
            elif self.kind == "integer":
                out = int(value)
                if out != float(value):
                    raise ValueError
            elif self.kind == "boolean":
                if isinstance(value, str):
                    if value.lower() not in ("true", "false", "1", "0"):
                        raise ValueError
                    out = value.lower() in ("true", "1")
                else:
                    out = bool(value)
            else:
                out = str(value)
        except (TypeError, ValueError):
            raise ValueError(f"parameter {self.name} = {value!r}: expected a {self.kind} value [{self.unit}]") from None
        if self.choices and out not in self.choices:
            raise ValueError(f"parameter {self.name} = {out!r}: must be one of {', '.join(self.choices)}")
        if self.kind in ("real", "integer"):
            if not np.isfinite(out):
                raise ValueError(f"parameter {self.name} = {out!r}: must be finite [{self.unit}]")
            if self.domain == "positive" and not out > 0:
                raise ValueError(f"parameter {self.name} = {out!r}: must be > 0 [{self.unit}]")
            if self.domain == "nonnegative" and not out >= 0:
                raise ValueError(f"parameter {self.name} = {out!r}: must be ≥ 0 [{self.unit}]")
        return out


@dataclass(frozen=True)
class Port:
    """A block of contiguous value references in the real store: ``vr0 … vr0 + size − 1``."""

    name: str
    vr0: int
    size: int

    @property
    def vrs(self) -> range:
        """Value references of the port's elements, in element order."""
        return range(self.vr0, self.vr0 + self.size)

    def variable_names(self) -> list[str]:
        """FMI names of the elements: ``name[1]`` … ``name[size]`` (or ``name`` for a scalar port)."""
        if self.size == 1 and "[" not in self.name:
            return [self.name]
        return structured_names(self.name, self.size)


class VectorSlave(Fmi2Slave):
    """pythonfmu slave whose reals live in one array indexed by value reference.

    Subclasses register their variables in ``__init__`` with :meth:`add_vector`, :meth:`add_scalar` and
    :meth:`add_parameter`, then implement ``do_step`` and :meth:`refresh_outputs`. ``self.real`` is the
    store; ``self.view(name)`` is the ndarray view of one port.
    """

    #: integer/boolean/string parameters that belong to this instance, not to the state it restores: a state
    #: set into it (fmi2SetFMUstate, e.g. a resumed copy of a run) keeps this instance's values
    INSTANCE_PARAMETERS: tuple[str, ...] = ()

    def __init__(self, **kwargs):
        #: version of rebcosim's own model binary (fmus/fmi2_python.c) running this instance; None under
        #: pythonfmu's binary (another platform, an FMU built without a C compiler) or outside an FMU
        self.wrapper = kwargs.pop("rebcosim_wrapper", None)
        super().__init__(**kwargs)
        if self.wrapper is None and kwargs.get("resources"):
            # pythonfmu 0.7's findClass (PySlaveInstance.cpp) Py_DECREFs the entry module's __dict__, a borrowed
            # reference, once per fmi2Instantiate: after two instances the module's globals are freed and the
            # host crashes. One extra reference per instance (this constructor runs once per instantiation)
            # balances it. rebcosim's own binary has no such fault.
            module = sys.modules.get(type(self).__module__)
            if module is not None:
                hold_forever(module.__dict__)
        self.real = np.zeros(0)
        self.ports: dict[str, Port] = {}
        self.causality: dict[str, Fmi2Causality] = {}
        self.parameters: dict[str, Parameter] = {}
        self.other: dict[str, int | bool | str] = {}  # integer, boolean and string parameters by name
        self.dirty = False  # an input changed since the lazy outputs were computed
        self._ranges: dict[tuple[int, int], list[int]] = {}
        self.failed = False

    # ---------------------------------------------------------------- registration
    def _grow(self, size: int) -> int:
        vr0 = len(self.vars)
        need = vr0 + size
        if self.real.size < need:
            grown = np.zeros(max(need, 2 * self.real.size))
            grown[: self.real.size] = self.real
            self.real = grown
        return vr0

    def add_vector(
        self,
        name: str,
        size: int,
        causality: Fmi2Causality,
        description: str,
        start: float = 0.0,
        initial: Fmi2Initial | None = None,
        variability: Fmi2Variability | None = None,
    ) -> Port:
        """Register ``name[1]`` … ``name[size]`` as Real variables with contiguous value references."""
        return self._add_block(name, size, causality, description, start, initial, variability, structured=True)

    def add_scalar(
        self,
        name: str,
        causality: Fmi2Causality,
        description: str,
        start: float = 0.0,
        initial: Fmi2Initial | None = None,
        variability: Fmi2Variability | None = None,
    ) -> Port:
        """Register one Real variable ``name``."""
        return self._add_block(name, 1, causality, description, start, initial, variability, structured=False)

    def _add_block(self, name, size, causality, description, start, initial, variability, structured):
        vr0 = self._grow(size)
        port = Port(name, vr0, size)
        names = structured_names(name, size) if structured else [name]
        for offset, var_name in enumerate(names):
            vr = vr0 + offset
            self.real[vr] = start
            var = Real(
                var_name,
                causality=causality,
                description=description,
                initial=initial,
                variability=variability,
                getter=(lambda vr=vr: float(self.real[vr])),
                setter=(lambda value, vr=vr: self._set_one(vr, value)),
            )
            self.register_variable(var, nested=False)
            assert var.value_reference == vr, "value references must follow the store"
        self.ports[name] = port
        self.causality[name] = causality
        return port

    def _set_one(self, vr, value):
        self.real[vr] = value
        self.dirty = True

    def add_parameter(self, spec: Parameter) -> None:
        """Register a parameter (fixed variability) whose start value is ``spec.default``."""
        self.parameters[spec.name] = spec
        description = f"{spec.description} [{spec.unit}]"
        if spec.choices:
            description += f" (one of: {', '.join(spec.choices)})"
        common = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed, description=description)
        if spec.kind == "real":
            self._add_block(spec.name, 1, start=float(spec.default), initial=None, structured=False, **common)
            return
        cls = {"integer": Integer, "boolean": Boolean, "string": String}[spec.kind]
        self._grow(1)
        self.real[len(self.vars)] = np.nan  # a non-real slot of the store
        self.other[spec.name] = spec.default
        var = cls(
            spec.name,
            getter=(lambda name=spec.name: self.other[name]),
            setter=(lambda value, name=spec.name: self.other.__setitem__(name, value)),
            **common,
        )
        self.register_variable(var, nested=False)

    # ---------------------------------------------------------------- access
    def view(self, name: str) -> np.ndarray:
        """The ndarray view of port ``name`` (writes go to the store)."""
        port = self.ports[name]
        return self.real[port.vr0 : port.vr0 + port.size]

    def parameter_values(self) -> dict:
        """Current values of all parameters, coerced to their Python types (``ValueError`` names a bad one)."""
        values = {}
        for name, spec in self.parameters.items():
            raw = self.real[self.ports[name].vr0] if spec.kind == "real" else self.other[name]
            values[name] = spec.coerce(raw)
        return values

    def port_names(self, causality: Fmi2Causality) -> list[str]:
        """Names of the ports of one causality, in registration order."""
        return [name for name, c in self.causality.items() if c == causality]

    def refresh_outputs(self) -> None:
        """Recompute the outputs that depend on the current inputs (feedthrough). Override."""

    def _contiguous(self, vrs):
        """``slice(lo, lo + n)`` when ``vrs`` is the list lo, lo+1, …, lo+n−1 (a port), else ``vrs`` itself.

        Turning 1000 Python ints into an index array costs more than the whole transfer otherwise; comparing the
        list with a cached range list is a C-level loop.
        """
        n = len(vrs)
        if type(vrs) is not list or n < 8:
            return vrs
        lo = vrs[0]
        if vrs[-1] - lo != n - 1:
            return vrs
        ref = self._ranges.get((lo, n))
        if ref is None:
            if len(self._ranges) > 256:
                self._ranges.clear()
            ref = self._ranges[(lo, n)] = list(range(lo, lo + n))
        return slice(lo, lo + n) if vrs == ref else vrs

    def get_real(self, vrs):
        try:
            if self.dirty:
                self.refresh_outputs()
                self.dirty = False
            return self.real[self._contiguous(vrs)].tolist()
        except Exception as exc:
            self.fail(exc, "fmi2GetReal")
            raise

    def set_real(self, vrs, values):
        try:
            self.real[self._contiguous(vrs)] = values
            self.dirty = True
        except Exception as exc:
            self.fail(exc, "fmi2SetReal")
            raise

    def get_integer(self, vrs):
        return [int(self.vars[vr].getter()) for vr in vrs]

    def get_boolean(self, vrs):
        return [bool(self.vars[vr].getter()) for vr in vrs]

    def get_string(self, vrs):
        return [str(self.vars[vr].getter()) for vr in vrs]

    def set_integer(self, vrs, values):
        for vr, value in zip(vrs, values, strict=False):
            self.vars[vr].setter(int(value))

    def set_boolean(self, vrs, values):
        for vr, value in zip(vrs, values, strict=False):
            self.vars[vr].setter(bool(value))

    def set_string(self, vrs, values):
        for vr, value in zip(vrs, values, strict=False):
            self.vars[vr].setter(str(value))

    # ---------------------------------------------------------------- errors
    def fail(self, exc: BaseException, where: str, user_error: bool = False) -> None:
        """Log ``exc`` with status error and keep this instance alive through pythonfmu's error path.

        The caller re-raises; pythonfmu then returns fmi2Fatal from the FMI function ``where``, or, with
        ``user_error`` (an invalid parameter) in an initialisation call of an FMU with rebcosim's wrapper, the
        wrapper returns fmi2Error.
        """
        self.failed = True
        self.log(f"{where}: {exc}", Fmi2Status.error)
        if self.wrapper is None:  # pythonfmu's binary releases these twice after an exception
            for obj in (self, self, self.log_queue, self.log_queue, type(self), type(self)):
                hold_forever(obj)
        if user_error:
            report_user_error(self.resources, type(self).__name__)

    def discard(self, message: str) -> bool:
        """Log ``message`` with status discard; ``do_step`` returns the result (False → fmi2Discard)."""
        self.log(message, Fmi2Status.discard)
        return False

    # ---------------------------------------------------------------- state
    def capture_state(self) -> dict:
        """Copies of the slave's own state beyond the store. Override (``dict[str, ndarray | scalar]``)."""
        return {}

    def restore_state(self, state: dict) -> None:
        """Inverse of :meth:`capture_state` (receives copies). Override."""

    def _get_fmu_state(self):
        try:
            return {
                "format": STATE_FORMAT,
                "real": self.real.copy(),
                "dirty": self.dirty,
                "other": dict(self.other),
                "slave": self.capture_state(),
            }
        except Exception as exc:
            self.fail(exc, "fmi2GetFMUstate")
            raise

    def _set_fmu_state(self, state):
        try:
            if int(state.get("format", -1)) != STATE_FORMAT:
                raise ValueError(f"FMU state format {state.get('format')!r}, this FMU reads {STATE_FORMAT}")
            if state["real"].shape != self.real.shape:
                raise ValueError(
                    f"FMU state holds {state['real'].size} reals, this FMU has {self.real.size}: another build"
                )
            self.real[:] = state["real"]
            self.other.update({k: v for k, v in state["other"].items() if k not in self.INSTANCE_PARAMETERS})
            self.restore_state(_deep_copy(state["slave"]))
            self.dirty = bool(state["dirty"])  # the store holds outputs consistent with its inputs unless dirty
        except Exception as exc:
            self.fail(exc, "fmi2SetFMUstate")
            raise

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        return state_to_bytes(state)

    @staticmethod
    def _fmu_state_from_bytes(data) -> dict:
        return state_from_bytes(data)


def report_user_error(resources: str | None, model_identifier: str) -> bool:
    """Tell this FMU's wrapper (``fmus/fmi2_python.c``) that the exception about to be raised on this thread
    is a user error, so that the initialisation call returns fmi2Error instead of fmi2Fatal.

    resources : str — the instance's resources folder; the model binary is ``../binaries/linux64/<id>.so``
    model_identifier : str — the FMU's model identifier (pythonfmu: the slave's class name)

    Returns False, doing nothing, where there is no such wrapper (another platform, an FMU built without it, a slave
    instantiated outside an FMU).

    >>> report_user_error(None, "RebcosimPeec")
    False
    """
    if not resources or sys.platform != "linux":
        return False
    path = Path(resources).parent / "binaries" / "linux64" / f"{model_identifier}.so"
    if not path.is_file():
        return False
    try:
        lib = ctypes.CDLL(str(path))  # loaded by the host already: the same library, one more reference
    except OSError:
        return False
    try:
        report = getattr(lib, "rebcosim_report_error", None)
        if report is None:  # pythonfmu's own binary
            return False
        report()
        return True
    finally:
        import _ctypes

        _ctypes.dlclose(lib._handle)  # give the reference back: fmi2FreeInstance unloads the binary as usual


def _deep_copy(tree):
    if isinstance(tree, dict):
        return {key: _deep_copy(value) for key, value in tree.items()}
    if isinstance(tree, np.ndarray):
        return tree.copy()
    return tree


def _flatten(tree, prefix: str, out: dict) -> None:
    for key, value in tree.items():
        if "/" in str(key):
            raise ValueError(f"state key {key!r} must not contain '/'")
        path = f"{prefix}/{key}" if prefix else str(key)
        if isinstance(value, dict):
            out[path + "/"] = np.zeros(0)  # marks a (possibly empty) sub-dict
            _flatten(value, path, out)
        elif value is None:
            out[path + "!none"] = np.zeros(0)
        else:
            array = np.asarray(value)
            if array.dtype == object:
                raise TypeError(f"state entry {path!r} of type {type(value).__name__} is not an array or scalar")
            out[path + ("" if isinstance(value, np.ndarray) else "!scalar")] = array


def state_to_bytes(state: dict) -> bytes:
    """Serialise a state tree (dicts of ndarrays, numbers, strings, booleans, None) as npz bytes.

    >>> s = {"t": 1.5, "x": np.arange(3.0), "sub": {"name": "zoh", "none": None}}
    >>> r = state_from_bytes(state_to_bytes(s))
    >>> r["t"], r["x"].tolist(), r["sub"]
    (1.5, [0.0, 1.0, 2.0], {'name': 'zoh', 'none': None})
    """
    flat: dict[str, np.ndarray] = {}
    _flatten(state, "", flat)
    buffer = io.BytesIO()
    np.savez(buffer, **flat)
    return buffer.getvalue()


def state_from_bytes(data: bytes) -> dict:
    """Inverse of :func:`state_to_bytes` (``allow_pickle=False``: the bytes cannot run code)."""
    tree: dict = {}
    with np.load(io.BytesIO(bytes(data)), allow_pickle=False) as archive:
        for path in archive.files:
            value = archive[path]
            if path.endswith("/"):
                parts, leaf = path[:-1].split("/"), None
            else:
                parts = path.split("/")
                leaf = parts[-1]
                parts = parts[:-1]
            node = tree
            for part in parts:
                node = node.setdefault(part, {})
            if leaf is None:
                continue
            if leaf.endswith("!none"):
                node[leaf[: -len("!none")]] = None
            elif leaf.endswith("!scalar"):
                node[leaf[: -len("!scalar")]] = value.item()
            else:
                node[leaf] = value
    return tree
