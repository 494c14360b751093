"""What the PEEC and SPH slaves share: parameters, initialisation, the guarded step, rollback, snapshots.

Bundled into each FMU with :mod:`.ports` (relative imports only). A subclass declares ``PARAMETERS``
and implements :meth:`CouplingSlave.register_ports`, :meth:`CouplingSlave.create_model`,
:meth:`CouplingSlave.advance` and :meth:`CouplingSlave.refresh_outputs`.

Step contract (docs/design.md §3.3): inputs set before ``doStep(t, H)`` are the values for the step (zero-order
hold, or with ``input_hold = "interpolate"`` the value at t + H, reached linearly from the previous one).
A step the model cannot converge returns fmi2Discard and leaves the whole state as before the step; an
output that would not be finite is never published (the step is discarded instead).
"""

from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np
from pythonfmu import Fmi2Causality
from pythonfmu.enums import Fmi2Status

from ..models.common import TapeGeometry
from .ports import Parameter, VectorSlave

_GEOMETRY = TapeGeometry()
MEMORY_LIMIT_VARIABLE = "REBCOSIM_MEMORY_LIMIT"


def memory_limit() -> tuple[int, str]:
    """(bytes, where from) a unit's model may need: ``$REBCOSIM_MEMORY_LIMIT`` [bytes] if set, else the machine's
    physical memory; ``ValueError`` for a variable that is not a positive number."""
    text = os.environ.get(MEMORY_LIMIT_VARIABLE, "").strip()
    if text:
        try:
            limit = int(float(text))
        except (ValueError, OverflowError):
            limit = 0
        if limit <= 0:
            raise ValueError(f"{MEMORY_LIMIT_VARIABLE} = {text!r}: expected a positive number of bytes")
        return limit, MEMORY_LIMIT_VARIABLE
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "the machine's physical memory"
    except (ValueError, OSError, AttributeError):  # no sysconf names on this platform: no limit known
        return 2**63 - 1, "no limit known"


def refuse_oversized(setting: str, estimate: int, what: str) -> None:
    """``ValueError`` starting with ``setting`` (e.g. ``"grid = 400x1800"``) when ``estimate`` [bytes] exceeds
    :func:`memory_limit`; ``what`` says what would need the memory."""
    limit, source = memory_limit()
    if estimate > limit:
        raise ValueError(
            f"{setting}: {what} would need about {estimate / 1e9:.3g} GB, more than the {limit / 1e9:.3g} GB "
            f"memory limit ({source}; set {MEMORY_LIMIT_VARIABLE} in bytes to change it)"
        )


COMMON_PARAMETERS = (
    Parameter("length", "real", _GEOMETRY.length, "m", "tape length along x (coupling grid)", domain="positive"),
    Parameter("width", "real", _GEOMETRY.width, "m", "tape width along y (coupling grid)", domain="positive"),
    Parameter(
        "input_hold",
        "string",
        "zoh",
        "-",
        "how inputs are held over a step: zoh = constant; interpolate = the value set before doStep(t, H) is the "
        "value at t+H, reached linearly from the previous step's value",
        choices=("zoh", "interpolate"),
    ),
    Parameter("snapshot_dir", "string", "", "-", "folder for field snapshots written during the run (empty: none)"),
    Parameter(
        "snapshot_interval",
        "real",
        0.0,
        "s",
        "simulated time between snapshots (0: after every step)",
        domain="nonnegative",
    ),
)


class CouplingSlave(VectorSlave):
    """Template of one coupled unit on an nw × nl coupling grid (cells k = 1 … N in FMI names)."""

    PARAMETERS: tuple[Parameter, ...] = COMMON_PARAMETERS
    INSTANCE_PARAMETERS = ("snapshot_dir",)  # a restored state (a resumed copy of a run) writes where this one does
    GRID_SHAPE: tuple[int, int] = (10, 45)  # set by the generated entry script of each build
    BUILD_PARAMETERS: dict = {}  # start values baked in at build time (the entry script sets them)

    def __init__(self, grid_shape=None, build_parameters=None, **kwargs):
        super().__init__(**kwargs)
        self.grid_shape = tuple(grid_shape if grid_shape is not None else self.GRID_SHAPE)
        nw, nl = self.grid_shape
        self.n_cells = nw * nl
        starts = dict(self.BUILD_PARAMETERS if build_parameters is None else build_parameters)
        for spec in self.PARAMETERS:
            default = spec.coerce(starts.get(spec.name, spec.default))
            self.add_parameter(replace(spec, default=default))
        self.register_ports(self.n_cells)
        self.has_feedthrough = bool(self.output_dependencies())
        self.model = None
        self.values: dict = {}
        self.t = 0.0
        self.next_snapshot = 0.0
        self.snapshot_count = 0

    # ------------------------------------------------------------------ to implement
    def register_ports(self, n: int) -> None:
        """Register the unit's inputs and outputs (n cells)."""
        raise NotImplementedError

    def create_model(self, values: dict):
        """Build the model from validated parameter values (``ValueError`` naming a bad parameter)."""
        raise NotImplementedError

    def advance(self, t: float, dt: float) -> None:
        """Advance the model from t to t + dt with the current inputs; may raise ConvergenceError."""
        raise NotImplementedError

    def write_snapshot(self, directory: str, t: float) -> None:
        """Write the field snapshot of time t [s] into ``directory``."""
        raise NotImplementedError

    def output_dependencies(self) -> dict[str, tuple[str, object]]:
        """Output port → (input port, pattern) for feedthrough outputs; outputs not listed depend on no input.

        pattern : "elementwise" (element k on input element k), "all", or a list with, per output element,
        the 0-based input elements it depends on.
        """
        return {}

    @classmethod
    def start_values(cls, parameters: dict) -> dict:
        """Every parameter's value: those of ``parameters`` coerced, the others their defaults."""
        return {spec.name: spec.coerce(parameters.get(spec.name, spec.default)) for spec in cls.PARAMETERS}

    @classmethod
    def check_memory(cls, nw: int, nl: int, values: dict) -> None:
        """``ValueError`` naming the grid or parameter whose model would exceed :func:`memory_limit`; cheap, so
        it runs before the slave is instantiated (ports of N cells) or its model is built."""

    @classmethod
    def check_build(cls, nw: int, nl: int, parameters: dict) -> None:
        """Validate build parameters without building a model (``ValueError`` naming the parameter)."""
        cls.check_memory(nw, nl, cls.start_values(parameters))
        instance = cls(instance_name="check", resources=None, grid_shape=(nw, nl), build_parameters=parameters)
        instance.validate(instance.parameter_values())

    def validate(self, values: dict) -> None:
        """Cheap checks of parameter values beyond their own domain (``ValueError`` naming the parameter)."""

    # ------------------------------------------------------------------ FMI
    def output_dependencies_by_name(self) -> dict[str, list[str]]:
        """Output variable name → input variable names, for :func:`..modelstructure.rewrite_model_structure`."""
        out: dict[str, list[str]] = {}
        for out_port, (in_port, pattern) in self.output_dependencies().items():
            outs, ins = self.ports[out_port].variable_names(), self.ports[in_port].variable_names()
            for k, name in enumerate(outs):
                if isinstance(pattern, str):
                    deps = [ins[k]] if pattern == "elementwise" else list(ins)
                else:
                    deps = [ins[int(j)] for j in pattern[k]]
                out.setdefault(name, []).extend(deps)
        return out

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.t = float(start_time)
        self.next_snapshot = float(start_time)

    def exit_initialization_mode(self):
        try:
            values = self.parameter_values()
            self.validate(values)
            self.values = values
            self.model = self.create_model(values)
            self.refresh_outputs()
            self.dirty = False
            self._snapshot_if_due(self.t)
        except Exception as exc:
            # invalid parameters raise ValueError naming them (Parameter.coerce, validate, the models' own checks;
            # ModelInputError is a ValueError): a user error, fmi2Error through rebcosim's FMI wrapper (fmus/shim.py)
            self.fail(exc, "fmi2ExitInitializationMode", user_error=isinstance(exc, ValueError))
            raise

    def do_step(self, current_time, step_size):
        try:
            return self._do_step(float(current_time), float(step_size))
        except Exception as exc:
            self.fail(exc, "fmi2DoStep")
            raise

    def _do_step(self, t: float, dt: float) -> bool:
        if self.model is None:
            return self.discard("doStep before the end of initialisation")
        if not (dt > 0 and math.isfinite(dt)):
            return self.discard(f"doStep: step size {dt!r} s must be positive and finite")
        if abs(t - self.t) > 1e-9 * max(1.0, abs(t)):
            return self.discard(f"doStep at t = {t!r} s, but the unit is at t = {self.t!r} s")
        bad = self.non_finite_inputs()
        if bad:
            return self.discard(f"doStep at t = {t!r} s: input {bad} is not finite")
        saved = self._get_fmu_state()
        try:
            self.advance(t, dt)
            self.compute_outputs()
            bad = self.non_finite_outputs()
            if bad:
                raise NonFiniteOutput(f"output {bad} came out non-finite")
        except Exception as exc:
            name = type(exc).__name__
            if name not in ("ConvergenceError", "ModelInputError", "NonFiniteOutput"):
                raise
            self._set_fmu_state(saved)
            self.dirty = False
            return self.discard(f"step t = {t!r} s, H = {dt!r} s rejected ({name}): {exc}")
        self.dirty = False
        self.t = t + dt
        self._snapshot_if_due(self.t)
        return True

    def non_finite_inputs(self) -> str:
        """Name of the first input port holding a NaN or infinity ("" if none)."""
        for name in self.port_names(Fmi2Causality.input):
            if not np.all(np.isfinite(self.view(name))):
                return name
        return ""

    def non_finite_outputs(self) -> str:
        """Name of the first output port holding a NaN or infinity ("" if none)."""
        for name in self.port_names(Fmi2Causality.output):
            if not np.all(np.isfinite(self.view(name))):
                return name
        return ""

    def refresh_outputs(self) -> None:
        """Recompute the outputs from the current inputs (the feedthrough getter path of ``get_real``).

        Non-finite inputs or outputs are logged as errors and the previous outputs are kept, so no NaN is
        ever read from an output.
        """
        if self.model is None or not self.has_feedthrough:
            return
        bad = self.non_finite_inputs()
        if bad:
            self.log(f"input {bad} is not finite: outputs keep their previous values", Fmi2Status.error)
            return
        before = self.real.copy()
        self.compute_outputs()
        bad = self.non_finite_outputs()
        if bad:
            self.real[:] = before
            self.log(f"output {bad} came out non-finite: outputs keep their previous values", Fmi2Status.error)

    def compute_outputs(self) -> None:
        """Write every output from the model and the current inputs into the store."""
        raise NotImplementedError

    def _snapshot_if_due(self, t: float) -> None:
        directory = self.values.get("snapshot_dir", "")
        if not directory or t < self.next_snapshot - 1e-12 * max(1.0, abs(t)):
            return
        os.makedirs(directory, exist_ok=True)
        self.write_snapshot(directory, t)
        self.snapshot_count += 1
        interval = self.values.get("snapshot_interval", 0.0)
        self.next_snapshot = t + interval if interval > 0 else t

    # ------------------------------------------------------------------ state
    def capture_state(self) -> dict:
        return {
            "t": self.t,
            "next_snapshot": self.next_snapshot,
            "snapshot_count": self.snapshot_count,
            "model": None if self.model is None else self.model.get_state(),
        }

    def restore_state(self, state: dict) -> None:
        self.t = float(state["t"])
        self.next_snapshot = float(state["next_snapshot"])
        self.snapshot_count = int(state["snapshot_count"])
        if state["model"] is not None:
            if self.model is None or self.parameter_values() != self.values:
                # a state restored into a fresh instance (e.g. deserialised in another process)
                values = self.parameter_values()
                self.validate(values)
                self.values = values
                self.model = self.create_model(values)
            self.model.set_state(state["model"])


class NonFiniteOutput(ArithmeticError):
    """An output came out NaN or infinite; the step that produced it is discarded."""
