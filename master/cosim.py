"""The co-simulation driver: the time loop over macro-steps, with iteration, rollback and step control.

Composition (docs/contributing.md §6: small objects chosen before the loop, one validated config each):

- :class:`~rebcosim.master.schemes.CouplingGraph` — connections checked against the units;
- a :class:`~rebcosim.master.schemes.Scheme` (Jacobi / Gauss–Seidel with its holds) — one evaluation;
- an :class:`~rebcosim.master.acceleration.Acceleration` and a convergence measure — the iteration;
- a :class:`~rebcosim.master.step_control.StepController` — step doubling;
- :class:`Observer` objects (IO's HDF5 recorder and progress bar) — told after each accepted step.

One macro-step [t, t + H]:

1. if the step may be repeated (iteration, adaptive step, or step cuts allowed), each unit gives a *fresh*
   FMU state (freed at the end of the attempt — never a reused handle, docs/theory/coupling.md §5.2 pitfall 2);
2. evaluate; with iteration, restore the states and evaluate again with the accelerated iterate until the
   convergence measure holds (``tolerance``) or k evaluations are done (``fixed``);
3. adaptive: the same from the same states with two steps H/2; the Richardson error accepts or rejects;
   The acceleration's columns reused from earlier steps are dropped when H differs from the last step's: the
   coupled map, and so its secants, depend on H (measured on quick.toml's start steps: 4.0 evaluations per step
   with no failed attempt, against 4.5 and one failed attempt when kept).
   An iteration that stagnates (``STAGNATION`` evaluations without a lower residual than its best, next to
   convergence or on a plateau: :meth:`CoSimulation._stagnates`) is restarted from its best evaluation without
   what the acceleration has learnt (:meth:`~rebcosim.master.acceleration.Acceleration.restart`): a secant model
   built farther out misleads where the coupled map is non-linear on the scale of the iteration's last updates;
4. a retryable failure (fmi2Discard, fmi2Error in doStep, no convergence) restores the states; an iterated step
   is first tried again at the same H with the acceleration's history of earlier steps dropped
   (:meth:`~rebcosim.master.acceleration.Acceleration.forget`, when it had any), then H is cut; below ``H_min``
   the run stops with :class:`~rebcosim.master.errors.StepTooSmall`;
5. a unit that ends the simulation inside the step (fmi2Discard with ``fmi2Terminated``) ends the run at its last
   successful time (:meth:`CoSimulation.advance`, :attr:`CoSimulation.ended`): the step is taken again up to it
   from the saved states, or finished there by the units that have not stepped yet; when a unit that cannot step
   back stands past it, the run ends at the step's start and :attr:`CoSimulation.ended` says so;
6. after fmi2Fatal no instance of that FMU is called again (FMI 2.0 §2.1.3), not even to free it.

Example (two units of the two-mass oscillator built by :mod:`rebcosim.master.oscillator_units`)::

    units = {"s1": Unit("s1", build_test_fmu("mass", out)), "s2": Unit("s2", build_test_fmu("coupled", out))}
    connections = [Connection("s2", ("F",), "s1", ("F",)),
                   Connection("s1", ("x", "v"), "s2", ("x1", "v1"))]
    sim = CoSimulation(units, connections, SchemeConfig(kind="gauss_seidel", order=("s1", "s2")),
                       StepConfig(H=1e-3))
    sim.initialize(0.0, 1.0); sim.run(1.0); sim.terminate()
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .acceleration import make_acceleration
from .config import (
    AccelerationConfig,
    Connection,
    ConvergenceConfig,
    PowerBond,
    SchemeConfig,
    StepConfig,
)
from .convergence import make_measure
from .errors import ConfigError, DivergenceError, MasterError, StepTooSmall, UnitTerminated, is_retryable
from .schemes import CouplingGraph, CouplingState, PassInfo, energy_residuals, make_scheme
from .step_control import StepController
from .strings import SLACK as STRING_SLACK
from .units import Unit, group_structured

__all__ = [
    "AccelerationConfig",
    "Connection",
    "ConvergenceConfig",
    "CoSimulation",
    "Observer",
    "PowerBond",
    "SchemeConfig",
    "StepConfig",
    "StepRecord",
]

CHECKPOINT_VERSION = 1
#: accepted-step records :attr:`CoSimulation.records` keeps: the newest, between this many and twice as many (a
#: run's memory must not grow with its length; the recorder's results.h5 holds every step)
RECORDS_KEPT = 10_000
STAGNATION = 2  # evaluations without a lower residual than the step's best that count as stagnation ...
STAGNATION_NEAR = 10.0  # ... when that best is within this factor of the tolerance, or ...
STAGNATION_PLATEAU = 2.0  # ... under an acceleration that learns, when they are within this factor of the best


@dataclass
class StepRecord:
    """Log of one accepted macro-step (preCICE iterations.log / convergence.log columns, docs/theory/coupling.md §3).

    - ``t``: time at the *end* of the step [s]; ``H``: its size [s];
    - ``iterations``: unit evaluations in the accepted attempt (1 without iteration; step doubling counts
      the coarse and both fine steps);
    - ``residuals``: convergence-measure norms of the iteration, in order (empty without iteration);
    - ``relaxation``: last relaxation factor of the acceleration (None for IQN-ILS updates / no iteration);
    - ``energy_residual``: Σ of the per-port energy residuals [J] (None without power bonds);
      ``energy_ports``: each port's δE [J], keyed ``"<force>|F"`` and ``"<force>|x"`` by the bond's force name;
    - ``wall_units``: wall time inside each unit's FMI calls during this step, rejected attempts included [s];
      ``wall_master``: the rest of the step's wall time [s];
    - ``rejected``: attempts rejected before this one (discard, divergence, error estimate);
    - ``error``: step-doubling error estimate (normalised, ≤ 1), None for fixed steps;
    - ``extra``: acceleration columns (``qn_columns``) and ``contraction`` (‖r_k‖/‖r_{k−1}‖, ρ_est).
    """

    t: float
    H: float
    iterations: int
    residuals: list[float]
    relaxation: float | None
    energy_residual: float | None
    wall_units: dict[str, float]
    wall_master: float
    rejected: int
    energy_ports: dict[str, float] = field(default_factory=dict)
    error: float | None = None
    extra: dict = field(default_factory=dict)


class Observer(Protocol):
    """Told about the run: IO's recorder and progress bar implement this."""

    def on_start(self, sim: CoSimulation) -> None: ...

    def on_step(self, sim: CoSimulation, record: StepRecord) -> None: ...

    def on_end(self, sim: CoSimulation) -> None: ...


class CoSimulation:
    """A coupled system of FMI 2.0 co-simulation units and the master's time loop.

    Parameters
    ----------
    units : dict[str, Unit] — the units by instance name (not yet instantiated).
    connections : list[Connection] — output → input wiring; every scalar input is fed at most once.
    scheme : SchemeConfig — Jacobi/Gauss–Seidel, hold, iteration, convergence, acceleration, power bonds, and the
        read order of feedthrough outputs (``read_order``: ours, or libcosim's and ecos's; see master/schemes.py).
    step : StepConfig — fixed or adaptive macro-step [s].
    observers : list[Observer] — told on start, after every accepted step, and on end.
    """

    def __init__(
        self,
        units: dict[str, Unit],
        connections: list[Connection],
        scheme: SchemeConfig,
        step: StepConfig,
        observers: list[Observer] | tuple = (),
    ):
        if not units:
            raise ConfigError("units: at least one unit is needed")
        self.units = dict(units)
        self.scheme_config = scheme
        self.step_config = step
        self.observers = list(observers)
        self.graph = CouplingGraph(self.units, connections)
        self.scheme = make_scheme(self.graph, scheme)
        self.acceleration = make_acceleration(scheme.acceleration)
        self.acceleration.initialize(self.scheme.primary_size)
        self.measure = make_measure(scheme.convergence)
        self.controller = StepController(step, order=1 if scheme.hold == "zoh" else 2)
        needs_rollback = scheme.iterative or step.mode == "adaptive" or step.H_min < step.H
        if needs_rollback:
            for name, unit in self.units.items():
                if not unit.capabilities.canGetAndSetFMUstate:
                    raise ConfigError(
                        f"unit {name!r} cannot get/set its FMU state (canGetAndSetFMUstate = false); iteration, "
                        "adaptive steps and step cuts need rollback"
                    )
        self._needs_rollback = needs_rollback
        self.t = None
        self.t_stop = None
        self.H = step.H
        self.step_index = 0
        self.records: list[StepRecord] = []
        self.state: CouplingState | None = None
        self._output_ports: dict[str, tuple[object, dict[str, list[int]]]] = {}
        self._initialized = False
        #: the :class:`~rebcosim.master.errors.UnitTerminated` of the unit that ended the run, None while it goes on
        self.ended: UnitTerminated | None = None
        self._ending: UnitTerminated | None = None  # a unit ended inside the step being retried up to its end
        #: every unit stands at :attr:`t` as the last accepted step left it, so its outputs are those of t (False
        #: while a step is under way, and after one failed or ended without the units set back)
        self.outputs_current = True

    # -- set-up -----------------------------------------------------------------------------------------
    def initialize(self, t0: float, t_stop: float) -> None:
        """Instantiate every unit, exchange initial values, leave initialisation mode [s]."""
        if not t_stop > t0:
            raise ConfigError(f"experiment: stop time {t_stop!r} must be after start time {t0!r}")
        modes = self.scheme.unit_modes()
        for name, unit in self.units.items():
            if name in modes:
                unit.parameters["input_hold"] = modes[name]
            unit.instantiate(t0, t_stop, exit_initialization=False)
        y = self._exchange_initial()
        for unit in self.units.values():
            unit.exit_initialization()
        y = self._exchange_initial()
        self.state = CouplingState(current=y, previous=None, H_prev=None, applied=y.copy())
        for name, unit in self.units.items():
            outputs = unit.names_by_causality("output")
            if outputs:
                port = unit.port(outputs)
                position = {n: i for i, n in enumerate(outputs)}
                groups = {b: [position[n] for n in ns] for b, ns in group_structured(outputs).items()}
                self._output_ports[name] = (port, groups)
        self.t, self.t_stop, self.H = float(t0), float(t_stop), self.step_config.H_start
        self._grid = (self.t, 0)  # fixed steps: t = anchor + k·H
        self._initialized = True
        for observer in self.observers:
            observer.on_start(self)

    def _exchange_initial(self) -> np.ndarray:
        """Outputs → inputs as they are (no hold), feedthrough units read after their inputs are set."""
        scheme, graph = self.scheme, self.graph
        y = np.zeros(graph.size)
        for name in graph.units:
            scheme._read_outputs(name, y)
        for c, port in enumerate(scheme.in_ports):
            graph.units[graph.connections[c].target_unit].set(port, y[graph.slices[c]])
        for name in graph.feedthrough_order:
            scheme._read_outputs(name, y)
            for c in graph.outputs[name]:
                graph.units[graph.connections[c].target_unit].set(scheme.in_ports[c], y[graph.slices[c]])
        return y

    # -- the loop ---------------------------------------------------------------------------------------
    def run(self, t_stop: float | None = None) -> None:
        """Advance to ``t_stop`` [s] (default: the stop time given to :meth:`initialize`)."""
        self._require_initialized()
        t_stop = self.t_stop if t_stop is None else float(t_stop)
        if t_stop > self.t_stop * (1 + 1e-12) + 1e-300:
            raise ConfigError(f"run: t_stop = {t_stop!r} is after the experiment's stop time {self.t_stop!r}")
        try:
            while self.t < t_stop and self.ended is None:
                self.advance(t_stop)
        finally:  # observers close their files and bars also when a step fails
            for observer in self.observers:
                observer.on_end(self)

    def advance(self, t_stop: float | None = None) -> StepRecord | None:
        """One accepted macro-step, not past ``t_stop`` [s]; returns (and records) its :class:`StepRecord`.

        A unit that ends the simulation inside the step (:class:`~rebcosim.master.errors.UnitTerminated`) ends the
        run: with rollback, the step is taken again from its start up to the unit's last successful time; without,
        a lone unit's step is accepted at that time (as ``fmpy.simulate_fmu`` records it), and with several units
        the run ends at the step's start (None is returned). :attr:`ended` says which unit ended it, and when.
        """
        self._require_initialized()
        if self.ended is not None:
            raise ConfigError(f"run: {self.ended}; no step can follow")
        t_stop = self.t_stop if t_stop is None else t_stop
        config = self.step_config
        t0_wall = time.perf_counter()
        unit_time0 = {name: unit.elapsed for name, unit in self.units.items()}
        rejected = 0
        forgotten = False  # the acceleration's history has been dropped for this step
        H = self.H
        while True:
            t_end = self._step_end(H, t_stop)
            H_try = t_end - self.t
            self.outputs_current = False
            if self._needs_rollback:
                # CouplingState arrays are never written in place (each step makes a new one): keep a reference
                snapshot, acc_state, fmu_states = self.state, self.acceleration.state(), self._get_states()
            else:
                snapshot = acc_state = fmu_states = None
            try:
                if config.mode == "adaptive":
                    result = self._doubling_step(H_try, fmu_states, snapshot)
                    H_next = self.controller.propose(H_try, result["error"])
                    if result["error"] > 1.0:
                        raise _ErrorTooLarge(H_next, result["error"])
                else:
                    result = self._substep(self.t, H_try, fmu_states)
                    if config.error == "hold":
                        result["error"] = self._hold_error(snapshot, H_try)
                        if fmu_states is not None and result["error"] > 1.0 and H_try > config.H_min * (1 + 1e-12):
                            raise _ErrorTooLarge(self.controller.shorter(H_try, result["error"]), result["error"])
                    H_next = self._next_fixed_step(H, t_end, rejected, result.get("error"))
            except UnitTerminated as exc:
                shorter = self._ending is None or exc.t_last < self._ending.t_last
                if fmu_states is not None and self.t < exc.t_last < t_end and shorter:
                    self._set_states(fmu_states)  # the same step again, up to where the unit ended
                    self._free_states(fmu_states)
                    self.state = snapshot
                    self.acceleration.restore(acc_state)
                    self._ending, H = exc, exc.t_last - self.t
                    continue
                self._ending = None
                try:
                    result = self._end_inside(exc, t_end, fmu_states)
                finally:
                    self._free_states(fmu_states)
                if result is None:
                    return None
                t_end, H_try, H_next = self.ended.t_last, self.ended.t_last - self.t, self.H
                break
            except Exception as exc:
                if fmu_states is None or not (is_retryable(exc) or isinstance(exc, _ErrorTooLarge)):
                    self._free_states(fmu_states)
                    raise
                self._set_states(fmu_states)
                self._free_states(fmu_states)
                self.state = snapshot
                self.acceleration.restore(acc_state)
                self.outputs_current = True
                rejected += 1
                if not forgotten and self.scheme_config.iterative and not isinstance(exc, _ErrorTooLarge):
                    forgotten = True  # first retry: the same step without what earlier steps taught the iteration
                    if self.acceleration.forget():
                        continue
                H = exc.H_next if isinstance(exc, _ErrorTooLarge) else H_try * config.cut_factor
                if H < config.H_min * (1 - 1e-12):
                    cause = exc.cause if isinstance(exc, _ErrorTooLarge) else exc
                    raise StepTooSmall(self.t, H, config.H_min, cause) from exc
                continue
            self._free_states(fmu_states)
            if self._ending is not None and t_end >= self._ending.t_last - 1e-9 * H_try:  # t + (t_last − t)
                self._ending, self.ended = None, self._ending
            break
        self.acceleration.end_step()
        self.t = t_end
        self.outputs_current = True
        if config.mode == "fixed" and t_end == self._grid[0] + (self._grid[1] + 1) * config.H:
            self._grid = (self._grid[0], self._grid[1] + 1)
        self.H = max(config.H_min, H_next)
        self.step_index += 1
        self._prune_strings()
        wall = time.perf_counter() - t0_wall
        wall_units = {name: unit.elapsed - unit_time0[name] for name, unit in self.units.items()}
        record = StepRecord(
            t=self.t,
            H=H_try,
            iterations=result["iterations"],
            residuals=result["residuals"],
            relaxation=self.acceleration.relaxation if self.scheme_config.iterative else None,
            energy_residual=sum(result["energy"].values()) if result["energy"] else None,
            wall_units=wall_units,
            wall_master=wall - sum(wall_units.values()),
            rejected=rejected,
            energy_ports=result["energy"],
            error=result.get("error"),
            extra=self._extra_columns(result["residuals"]),
        )
        self.records.append(record)
        if len(self.records) > 2 * RECORDS_KEPT:  # trimmed by halves: O(1) per step on average
            del self.records[:-RECORDS_KEPT]
        for observer in self.observers:
            observer.on_step(self, record)
        return record

    def _end_inside(self, exc: UnitTerminated, t_end: float, fmu_states: dict | None) -> dict | None:
        """A unit ended the simulation at ``exc.t_last`` inside the step [t, t_end], and the step is not taken
        again (no FMU states kept, or the unit ended at the end of a step already taken again): finish the step
        at that time, or end the run at t. Returns the step's result, or None when the run ends at t.

        When no unit stands past ``t_last`` (the unit that ended stepped first in the pass, it is alone, or the
        units before it stepped exactly to that time), the units that have not stepped yet step to ``t_last``
        with their inputs held for that shorter step (:meth:`Scheme.evaluate`, the others ``done``) and the step
        is accepted there: one row with every unit at ``t_last``, as ``fmpy.simulate_fmu`` records a lone FMU.
        Otherwise no row after t can hold every unit at one time (FMI 2.0 §4.2.3 lets a unit end anywhere inside
        a step, and a unit that stepped past that time cannot step back without its FMU state): the run ends at
        t with every row up to it (the units set back to t when their states were kept), and :attr:`ended` says
        which units stood where."""
        t, t_last = self.t, exc.t_last
        # None: the pass that failed did not start at t (the second half-step of step doubling)
        stepped = list(self.scheme.stepped) if exc.t == t else None
        ahead = {name: t_end for name in stepped or ()}
        if stepped is not None and t_last > t and not (stepped and t_end > t_last + 1e-9 * (t_end - t)):
            done = {exc.unit, *stepped}
            while True:
                try:
                    info = self.scheme.evaluate(t, t_last - t, self.state, None, done=done)
                except UnitTerminated as again:  # another unit ended inside [t, t_last]
                    if again.t_last < t_last - 1e-9 * (t_last - t) or not again.t_last > t:
                        exc, t_end = again, t_last
                        ahead = {name: t_last for name in [*done, *self.scheme.stepped]}
                        break
                    done |= {again.unit, *self.scheme.stepped}
                    continue
                self.state = CouplingState(info.y, self.state.current, t_last - t, info.applied)
                self.ended = exc
                return {"iterations": 1, "residuals": [], "energy": {}}
        if fmu_states is not None:  # every unit back at t: the rows up to t are the results
            self._set_states(fmu_states)
            self.outputs_current = True
            note = ""
            if exc.t_last > t:
                note = (
                    f"inside the step [{t!r}, {t_end!r}] s, which could not be finished at that time; every unit was "
                    f"set back to the step's start (its FMU state), so the results end at t = {t!r} s"
                )
            self.ended = UnitTerminated(exc.unit, exc.t, exc.H, exc.t_last, exc.said, note=note)
        elif ahead:
            self.ended = self._stuck(exc, t_end, ahead)
        else:  # it ended at the step's start, before any unit stepped
            self.ended, self.outputs_current = exc, True
        return None

    def _stuck(self, exc: UnitTerminated, t_end: float, ahead: dict[str, float]) -> UnitTerminated:
        """The :class:`UnitTerminated` of a run that ends at the step's start t because the units in ``ahead``
        stepped past the time the unit ended at (to the times given) and cannot step back."""
        t = self.t
        where = ", ".join(f"{name!r} to t = {at!r} s" for name, at in ahead.items())
        cannot = [name for name in ahead if not self.units[name].capabilities.canGetAndSetFMUstate]
        if cannot:
            why = f"{', '.join(map(repr, cannot))} cannot get and set its FMU state (canGetAndSetFMUstate = false)"
            hint = f"put {exc.unit!r} first in scheme.order"
        else:
            why = "this run keeps no FMU states to step back to (no iteration, fixed steps, no step cuts)"
            hint = (
                f"put {exc.unit!r} first in scheme.order, or set experiment.step_control.H_min below "
                "experiment.step so that the step is taken again up to that time"
            )
        note = (
            f"inside the step [{t!r}, {t_end!r}] s, after {where} had stepped; {why}, so the results end at "
            f"t = {t!r} s, the start of that step (no row after it would hold every unit at one time); for rows up "
            f"to t = {exc.t_last!r} s, {hint}"
        )
        return UnitTerminated(exc.unit, exc.t, exc.H, exc.t_last, exc.said, note=note)

    def _extra_columns(self, residuals: list[float]) -> dict:
        """Acceleration columns plus ``contraction`` = ‖r_k‖/‖r_{k−1}‖ of the last two evaluations: ρ_est of the
        fixed-point map for plain iteration (docs/theory/coupling.md §3)."""
        extra = self.acceleration.log_columns()
        if len(residuals) >= 2 and residuals[-2] > 0:
            extra["contraction"] = residuals[-1] / residuals[-2]
        return extra

    def _next_fixed_step(self, H: float, t_end: float, rejected: int, error: float | None) -> float:
        """The nominal size of the fixed step after one of nominal size H [s] ended at t_end [s]. Within the first
        grid interval, a run started at H_start lets its step grow with the time since the start (H_start,
        H_start, 2·H_start, 4·H_start, …: the step ends t₀ + H_start·2ᵏ, which a run at H_start/4 passes through
        too); after a cut the step grows by ``factor_max`` per accepted step, or with ``error = "hold"`` by
        clip(safety·e^{−1/2}, 1, factor_max) for the step's hold error e; never beyond H."""
        config = self.step_config
        if H >= config.H:
            return config.H
        since_start = t_end - self._grid[0]
        if not rejected and since_start < config.H * (1 - 1e-12):
            return min(config.H, max(H, since_start))
        grow = config.factor_max
        if error is not None and error > 0:
            grow = min(config.factor_max, max(1.0, config.safety * error**-0.5))
        return min(config.H, H * grow)

    def _step_end(self, H: float, t_stop: float) -> float:
        """End of the next step of nominal size H [s], not past t_stop. Fixed steps land on the grid t₀ + k·H
        (as fmpy's simulate_fmu does, so step sizes match fmpy's bit for bit); after a cut, the steps grow back
        without crossing the next grid point."""
        if self.step_config.mode == "fixed":
            anchor, k = self._grid
            next_grid = anchor + (k + 1) * self.step_config.H
            t_end = self.t + H
            if H >= self.step_config.H or t_end > next_grid or next_grid - t_end < 1e-6 * H:
                t_end = next_grid
        else:
            t_end = self.t + H
        if t_end > t_stop or t_stop - t_end < 1e-6 * H:  # never step past t_stop, never leave a sliver
            t_end = t_stop
        return t_end

    def _hold_error(self, before: CouplingState | None, H: float) -> float:
        """The hold error (:meth:`StepController.hold_error`) of the step just taken from ``before``, on the Real
        primary data (what an iteration feeds back; every Real value without one); 0 without two earlier points."""
        if before is None or before.previous is None or not before.H_prev:
            return 0.0
        scheme = self.scheme
        if self.scheme_config.iterative:
            pick = lambda y: y[scheme.primary_index][scheme.primary_real]
        else:
            pick = lambda y: y[scheme.graph.real_index]
        return self.controller.hold_error(
            pick(self.state.current),
            pick(before.current),
            pick(before.previous),
            H,
            before.H_prev,
            self.scheme_config.hold,
        )

    def _doubling_step(self, H, fmu_states, snapshot) -> dict:
        """Step doubling: coarse H, then two H/2 from the same state; returns the fine result + error."""
        t = self.t
        coarse = self._substep(t, H, fmu_states)
        y_coarse = self.state.current.copy()
        self._set_states(fmu_states)
        self.state = snapshot
        first = self._substep(t, 0.5 * H, fmu_states)
        mid_states = self._get_states()
        try:
            second = self._substep(t + 0.5 * H, 0.5 * H, mid_states)
        finally:
            self._free_states(mid_states)
        real = self.graph.real_index  # a discrete value has no error estimate: it is held, not integrated
        error = self.controller.error(y_coarse[real], self.state.current[real])
        energy = {k: first["energy"].get(k, 0.0) + second["energy"].get(k, 0.0) for k in first["energy"]}
        return {
            "iterations": coarse["iterations"] + first["iterations"] + second["iterations"],
            "residuals": first["residuals"] + second["residuals"],
            "energy": energy,
            "error": error,
        }

    def _substep(self, t: float, H: float, fmu_states) -> dict:
        """Evaluate (and iterate) one step [t, t + H] and commit the coupling state; raises if it fails."""
        scheme, cfg = self.scheme, self.scheme_config
        state = self.state
        residuals: list[float] = []
        if not cfg.iterative:
            info = scheme.evaluate(t, H, state, None)
            evaluations = 1
        else:
            # the primary data; the acceleration and the measure see its Real part only, the discrete part (None
            # without one) goes in as the last evaluation gave it and must come out unchanged (master/schemes.py)
            index, real, discrete = scheme.primary_index, scheme.primary_real, scheme.primary_discrete
            u = state.current[index].copy()
            if cfg.predictor == "linear" and state.previous is not None and state.H_prev:
                # the line through tₙ₋₁, tₙ at tₙ₊₁
                u[real] += (H / state.H_prev) * (u[real] - state.previous[index][real])
            if state.H_prev and abs(H - state.H_prev) > 1e-9 * H:
                self.acceleration.forget()  # reused columns are differences of the coupled map of another H
            self.acceleration.start_step()
            error_check = cfg.convergence.criterion == "error"
            evaluations = 0
            best, worse = None, 0  # (norm, u, g) of the step's best evaluation; evaluations since it
            while True:
                if evaluations > 0:
                    self._set_states(fmu_states)
                info = scheme.evaluate(t, H, state, u)
                evaluations += 1
                g = info.y[index]
                norm = self.measure.norm(g[real] - u[real], g[real])
                settled = discrete is None or np.array_equal(g[discrete], u[discrete])
                residuals.append(norm)
                if cfg.iteration == "fixed":
                    if evaluations >= cfg.max_iterations:
                        break
                elif norm <= self.measure.limit and settled:
                    if not error_check:
                        break
                    # criterion = "error": the acceleration's next iterate says how far G(u) is from the fixed
                    # point; accept G(u) if that is within the tolerance too, else go on from that iterate
                    x = self.acceleration.accelerate(u[real], g[real])
                    error = self.measure.norm(x - g[real], g[real])
                    if error <= self.measure.limit:
                        break
                    if evaluations >= cfg.max_iterations:
                        detail = (
                            "the residual is within the tolerance but the acceleration's estimate of the error left "
                            f"is not ({error:.3g}; converged at ≤ {self.measure.limit:.3g})"
                        )
                        raise DivergenceError(t, H, evaluations, residuals, detail)
                    u = g.copy()
                    u[real] = x
                    continue
                elif evaluations >= cfg.max_iterations:
                    raise DivergenceError(t, H, evaluations, residuals, "" if settled else self._unsettled(u, g))
                if best is None or norm < best[0]:
                    best, worse = (norm, u, g.copy()), 0
                else:
                    worse += 1
                # the Real data stagnating (not discrete values still changing: a restart of the secant model would
                # not change them)
                if cfg.iteration == "tolerance" and settled and self._stagnates(residuals, best[0], worse):
                    x, source, worse = self.acceleration.restart(best[1][real], best[2][real]), best[2], 0
                else:
                    x, source = self.acceleration.accelerate(u[real], g[real]), g
                if discrete is None:
                    u = x
                else:  # the discrete values as that evaluation gave them
                    u = source.copy()
                    u[real] = x
                if not np.all(np.isfinite(u)):
                    raise DivergenceError(t, H, evaluations, residuals, "the iterate is not finite")
        energy = self._energy(info, state)
        self.state = CouplingState(current=info.y, previous=state.current, H_prev=H, applied=info.applied)
        return {"iterations": evaluations, "residuals": residuals, "energy": energy}

    def _stagnates(self, residuals: list[float], best: float, worse: int) -> bool:
        """The restart rule: ``worse`` ≥ STAGNATION evaluations without a residual below the step's ``best``, either
        next to convergence (best ≤ STAGNATION_NEAR × the limit) or on a plateau (each of them ≤ STAGNATION_PLATEAU ×
        best) under an acceleration that learns. A plateau is where a secant model built farther out has stopped
        helping (the 77 K reversal at H = 6 s: 33.9, 36.1, 36 × the tolerance, docs/coupling-stability.md §3.1); an
        excursion farther out is a secant model still gathering columns (IQN-ILS on a linear map whose residual
        rises 17× before it converges in m + 1 updates) and is let run; a plain pass from the best evaluation would
        only repeat it."""
        if worse < STAGNATION:
            return False
        if best <= STAGNATION_NEAR * self.measure.limit:
            return True
        return self.acceleration.learns and max(residuals[-STAGNATION:]) <= STAGNATION_PLATEAU * best

    def _unsettled(self, u: np.ndarray, g: np.ndarray) -> str:
        """Which discrete value of the primary data the last evaluation changed: no fixed point was reached."""
        discrete = self.scheme.primary_discrete
        i = discrete[np.flatnonzero(g[discrete] != u[discrete])[0]]
        position, graph = int(self.scheme.primary_positions[i]), self.graph
        return (
            f"the discrete value {graph.label(position)} still changed in the last evaluation "
            f"({graph.shown(position, u[i])} in, {graph.shown(position, g[i])} out): a discrete value converges "
            "only by holding"
        )

    def _prune_strings(self) -> None:
        """Drop the String codes no coupling state holds any more (master/strings.py), once they pile up."""
        graph, s = self.graph, self.state
        n = graph.string_positions.size
        if n and len(graph.strings) > 3 * n + STRING_SLACK:
            graph.strings.keep(graph.strings_in_use(s.current, s.previous, s.applied))

    def _energy(self, info: PassInfo, state: CouplingState) -> dict[str, float]:
        result = {}
        for bond_config, (_, fi, _, di), record in zip(
            self.scheme_config.bonds, self.scheme.bonds, info.bonds, strict=True
        ):
            dE_F, dE_x = energy_residuals(record, state.current[fi], info.y[fi], state.current[di], info.y[di])
            result[f"{bond_config.force}|F"] = dE_F
            result[f"{bond_config.force}|x"] = dE_x
        return result

    # -- FMU states -------------------------------------------------------------------------------------
    def _get_states(self) -> dict:
        return {name: unit.get_state() for name, unit in self.units.items()}

    def _set_states(self, states: dict) -> None:
        for name, unit in self.units.items():
            unit.set_state(states[name])

    def _free_states(self, states: dict | None) -> None:
        if states is None:
            return
        self._spread_fatal()  # a unit in fmi2Fatal, or of the same FMU as one, frees nothing (Unit.free_state)
        for name, unit in self.units.items():
            if states.get(name) is not None:
                unit.free_state(states[name])
                states[name] = None

    # -- results, checkpoints ---------------------------------------------------------------------------
    def outputs(self) -> dict[str, np.ndarray]:
        """Current value of every output: ``"unit.var"`` → 0-d array for scalars, ``"unit.base"`` → 1-D array
        (in index order) for structured vectors ``base[1] … base[N]``."""
        self._require_initialized()
        result = {}
        for name, (port, groups) in self._output_ports.items():
            values = self.units[name].get(port)
            for base, indices in groups.items():
                result[f"{name}.{base}"] = values[indices].copy() if len(indices) > 1 else np.array(values[indices[0]])
        return result

    def coupling_values(self) -> dict[str, np.ndarray]:
        """Coupling vector at the current time, by connection label (a String connection's values as texts)."""
        return {conn.label: self.graph.values(c, self.state.current) for c, conn in enumerate(self.graph.connections)}

    def checkpoint(self) -> dict:
        """Everything needed to continue bit-identically: serialised FMU states and the loop state (picklable)."""
        self._require_initialized()
        units = {}
        for name, unit in self.units.items():
            handle = unit.get_state()
            try:
                units[name] = unit.serialize_state(handle)
            finally:
                unit.free_state(handle)
        s = self.state
        return {
            "version": CHECKPOINT_VERSION,
            "t": self.t,
            "t_stop": self.t_stop,
            "H": self.H,
            "step_index": self.step_index,
            "grid": self._grid,
            "units": units,
            "coupling": {
                "current": s.current.copy(),
                "previous": None if s.previous is None else s.previous.copy(),
                "H_prev": s.H_prev,
                "applied": s.applied.copy(),
            },
            "acceleration": self.acceleration.state(),
            "strings": self.graph.strings.texts(self.graph.strings_in_use(s.current, s.previous, s.applied)),
        }

    def restore(self, checkpoint: dict) -> None:
        """Continue from a :meth:`checkpoint`, after :meth:`initialize` with the same units and start time (the
        stop time may be later than the checkpointed run's)."""
        self._require_initialized()
        if checkpoint.get("version") != CHECKPOINT_VERSION:
            raise ConfigError(f"checkpoint version {checkpoint.get('version')!r}: expected {CHECKPOINT_VERSION}")
        missing = set(self.units) - set(checkpoint["units"])
        if missing:
            raise ConfigError(f"checkpoint has no state for unit(s) {sorted(missing)}")
        coupling = checkpoint["coupling"]
        if coupling["current"].shape != (self.graph.size,):
            raise ConfigError(
                f"checkpoint coupling vector has {coupling['current'].size} values, this system {self.graph.size}"
            )
        for name, unit in self.units.items():
            handle = unit.deserialize_state(checkpoint["units"][name])
            try:
                unit.set_state(handle)
            finally:
                unit.free_state(handle)
        self.state = CouplingState(
            current=coupling["current"].copy(),
            previous=None if coupling["previous"] is None else coupling["previous"].copy(),
            H_prev=coupling["H_prev"],
            applied=coupling["applied"].copy(),
        )
        self.acceleration.restore(checkpoint["acceleration"])
        self.graph.strings.restore(checkpoint.get("strings", {}))  # the texts of its String codes
        if checkpoint["t"] > self.t_stop:
            raise ConfigError(f"checkpoint at t = {checkpoint['t']!r} s is after the stop time {self.t_stop!r} s")
        self.t, self.H = checkpoint["t"], checkpoint["H"]  # t_stop stays the one given to initialize
        self.step_index = checkpoint["step_index"]
        self._grid = tuple(checkpoint["grid"])

    def terminate(self, report: bool = True) -> None:
        """Terminate and free every unit (each as far as the FMI state machine allows: :meth:`Unit.terminate`);
        after fmi2Fatal, neither that unit nor any other instance of its FMU is called (FMI 2.0 §2.1.3).

        report : bool — raise the first unit's failure; False after a failed run, whose own error is the one to
            report (the clean-up's would hide it)
        """
        errors = []
        self._spread_fatal()
        for unit in self.units.values():
            try:
                unit.terminate()
            except MasterError as exc:  # terminate the others anyway
                errors.append(exc)
        self._initialized = False
        if errors and report:
            raise errors[0]

    def _spread_fatal(self) -> None:
        """After one unit's fmi2Fatal no instance of its FMU (the same GUID) may be called (FMI 2.0 §2.1.3)."""
        fatal = {u.model_description.guid: u.name for u in self.units.values() if u.fatal}
        for unit in self.units.values():
            if fatal and not unit.fatal and unit.model_description.guid in fatal:
                unit.fatal_elsewhere(fatal[unit.model_description.guid])

    def _require_initialized(self) -> None:
        if not self._initialized:
            raise ConfigError("CoSimulation.initialize(t0, t_stop) must be called first")


class _ErrorTooLarge(Exception):
    """Step-doubling rejection (internal): the proposed smaller step."""

    def __init__(self, H_next: float, error: float):
        self.H_next, self.error = H_next, error
        self.cause = f"step-doubling error estimate {error:.3g} > 1"
        super().__init__(self.cause)
