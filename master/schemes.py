"""The coupling graph and one evaluation of a macro-step: Jacobi or Gauss–Seidel (docs/theory/coupling.md §1).

:class:`CouplingGraph` checks the connections against the units' model descriptions and lays all connected
scalars out in one flat vector (connection c owns the slice ``graph.slices[c]``). :class:`CouplingState` is
the loop's own state: the coupling values at tₙ and tₙ₋₁, the previous step size and the values last set
into each input (the start of an interpolating unit's ramp).

A scheme's :meth:`~Scheme.evaluate` takes every unit from tₙ to tₙ + H once, with the inputs its hold gives,
and returns the new coupling vector y:

- :class:`JacobiScheme`: every unit steps from the tₙ values (or the iterate); then outputs are read.
- :class:`GaussSeidelScheme`: units step in ``order``; each sees the new outputs of the units before it;
  the data fed back from later units (the "primary" data that an iteration accelerates) is the iterate or
  the tₙ value.

Read order (``SchemeConfig.read_order``):

- ``inputs_first`` (default): after the pass, a unit with direct feedthrough whose inputs were stale when it
  stepped gets the new inputs and its outputs are read again (in feedthrough order): a force output
  F = c_k(x₂ − x₁) must be read *after* x₁ⁿ⁺¹ is set, or the master adds a delay (docs/theory/coupling.md §2.6,
  §5.4). The value passed on is F(sₙ₊₁, x₁ⁿ⁺¹). A unit whose feedthrough outputs feed nothing
  gets its new inputs after the pass too, so the outputs recorded for tₙ₊₁ are those of the inputs at tₙ₊₁.
- ``outputs_first``: every output is read once, right after the steps, before any new input is set; the new
  inputs reach the units only before their next doStep. The value passed on is F(sₙ₊₁, x₁ⁿ), one more step of
  delay on the feedthrough path. This is what libcosim's and ecos's fixed-step algorithms do (read all
  outputs, then transfer), so the master reproduces their trajectories with it.

The orders differ only where a unit has direct feedthrough from a connected input to a connected output (the
ModelStructure dependencies); for a system without it, or in an iterated pass (the inputs are the iterate,
already set before the step), both give the same numbers.

Discrete values (Integer, Enumeration, Boolean and String connections; a String stands in the vector as its
code, master/strings.py) are held constant over the step as they are, whatever ``SchemeConfig.hold`` says:
interpolation and extrapolation apply to Real connections only, and a unit's ``input_hold`` is decided by its
Real inputs. In an iterated step the acceleration and the convergence measure see the Real part of the primary
data only (:attr:`Scheme.primary_real`); the discrete part is taken as the last evaluation gave it (plain
substitution) and the step converges only when it equals the values that evaluation started from
(:attr:`Scheme.primary_discrete`, master/cosim.py). A discrete value has no neighbourhood: a relaxed or secant
update of it is no value of its type, and a norm that mixed mode numbers or string codes with forces [N] would
measure nothing. At a fixed point it must hold exactly.

For each :class:`~rebcosim.master.config.PowerBond` the pass records what the energy residual needs
(:func:`energy_residuals`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import Connection, PowerBond, SchemeConfig
from .errors import ConfigError
from .holds import make_hold
from .strings import StringTable
from .units import _STRUCTURED, PORT_TYPES, Unit


class CouplingGraph:
    """Connections checked against the units, with flat-vector slices, ports and the feedthrough order.

    ``kinds[c]`` is connection c's FMI type; ``discrete`` marks the flat positions of the non-Real ones,
    ``real_index`` selects the Real ones (a slice when every connection is Real) and ``strings`` holds the texts
    of the String connections' codes."""

    def __init__(self, units: dict[str, Unit], connections: list[Connection]):
        self.units = units
        self.connections = list(connections)
        self.strings = StringTable()
        self.kinds: list[str] = []
        self.slices: list[slice] = []
        self.inputs: dict[str, list[int]] = {name: [] for name in units}
        self.outputs: dict[str, list[int]] = {name: [] for name in units}
        seen_targets: dict[tuple[str, str], str] = {}
        offset = 0
        for index, conn in enumerate(self.connections):
            for unit_name, side in ((conn.source_unit, "source"), (conn.target_unit, "target")):
                if unit_name not in units:
                    raise ConfigError(f"connection {conn.label}: no unit named {unit_name!r} ({side})")
            source, target = units[conn.source_unit], units[conn.target_unit]
            for unit, names, causality in ((source, conn.source_vars, "output"), (target, conn.target_vars, "input")):
                for var_name in names:
                    var = unit.variables.get(var_name)
                    if var is None:
                        raise ConfigError(f"connection {conn.label}: unit {unit.name!r} has no variable {var_name!r}")
                    if var.causality != causality:
                        raise ConfigError(
                            f"connection {conn.label}: {unit.name}.{var_name} has causality {var.causality!r}, "
                            f"expected {causality!r}"
                        )
                    if var.type not in PORT_TYPES:
                        raise ConfigError(
                            f"connection {conn.label}: {unit.name}.{var_name} is {var.type}; connections carry "
                            f"{', '.join(PORT_TYPES)} variables"
                        )
            for s_name, t_name in zip(conn.source_vars, conn.target_vars, strict=False):
                s_type, t_type = source.variables[s_name].type, target.variables[t_name].type
                if s_type != t_type:
                    raise ConfigError(
                        f"connection {conn.label}: {source.name}.{s_name} is {s_type} but {target.name}.{t_name} "
                        f"is {t_type}; a connection joins variables of one FMI type"
                    )
            for var_name in conn.target_vars:
                key = (conn.target_unit, var_name)
                if key in seen_targets:
                    raise ConfigError(
                        f"connection {conn.label}: input {conn.target_unit}.{var_name} is already fed by "
                        f"{seen_targets[key]}"
                    )
                seen_targets[key] = conn.label
            n = len(conn.source_vars)
            self.slices.append(slice(offset, offset + n))
            self.kinds.append(source.variables[conn.source_vars[0]].type)
            offset += n
            self.outputs[conn.source_unit].append(index)
            self.inputs[conn.target_unit].append(index)
        self.size = offset
        self.discrete = np.zeros(offset, dtype=bool)
        self.string_positions = np.zeros(0, dtype=int)
        for sl, kind in zip(self.slices, self.kinds, strict=True):
            self.discrete[sl] = kind != "Real"
            if kind == "String":
                self.string_positions = np.concatenate([self.string_positions, np.arange(sl.start, sl.stop)])
        self.real_index = _index(np.flatnonzero(~self.discrete), offset)
        self.feedthrough = self._feedthrough()
        self.feedthrough_order = self._topological_order()
        #: units whose only outputs with direct feedthrough from a connected input feed nothing: read again only
        #: for the record, after the feedthrough units (``inputs_first``)
        self.recorded_feedthrough = [
            name
            for name, unit in self.units.items()
            if not self.feedthrough[name] and self._depends_on_connected_input(name, unit.feedthrough())
        ]

    def label(self, position: int) -> str:
        """``"a.n → b.k"``: the connection scalar at a flat position of the coupling vector."""
        c = next(c for c, sl in enumerate(self.slices) if sl.start <= position < sl.stop)
        conn, j = self.connections[c], position - self.slices[c].start
        return f"{conn.source_unit}.{conn.source_vars[j]} → {conn.target_unit}.{conn.target_vars[j]}"

    def shown(self, position: int, value: float) -> str:
        """A value at a flat position as a user reads it: a String's text, an integer without ".0"."""
        c = next(c for c, sl in enumerate(self.slices) if sl.start <= position < sl.stop)
        if self.kinds[c] == "String":
            return repr(self.strings.text(value).decode("utf-8", "replace"))
        if self.kinds[c] == "Boolean":
            return "true" if value else "false"
        return f"{value:g}"

    def values(self, c: int, y: np.ndarray) -> np.ndarray:
        """Connection c's values in the coupling vector y (a String connection's as texts, dtype object)."""
        values = y[self.slices[c]].copy()
        if self.kinds[c] != "String":
            return values
        return np.array([self.strings.text(v).decode("utf-8", "replace") for v in values], dtype=object)

    def strings_in_use(self, *vectors: np.ndarray | None) -> set[float]:
        """The String codes these coupling vectors hold."""
        return {v for y in vectors if y is not None for v in y[self.string_positions].tolist()}

    def _depends_on_connected_input(self, name: str, deps: dict[str, set[str]]) -> bool:
        connected_inputs = {v for c in self.inputs[name] for v in self.connections[c].target_vars}
        return any(inputs & connected_inputs for inputs in deps.values())

    def _feedthrough(self) -> dict[str, bool]:
        """Whether any connected output of a unit depends directly on a connected input of it."""
        result = {}
        for name, unit in self.units.items():
            deps = unit.feedthrough()
            connected_inputs = {v for c in self.inputs[name] for v in self.connections[c].target_vars}
            outputs = [v for c in self.outputs[name] for v in self.connections[c].source_vars]
            result[name] = any(deps.get(v, set()) & connected_inputs for v in outputs)
        return result

    def _topological_order(self) -> list[str]:
        """Units in an order where a feedthrough unit comes after the feedthrough units feeding it."""
        remaining = [name for name in self.units if self.feedthrough[name]]
        order: list[str] = []
        while remaining:
            ready = [
                name
                for name in remaining
                if not any(
                    self.connections[c].source_unit in remaining and self.connections[c].source_unit != name
                    for c in self.inputs[name]
                )
            ]
            if not ready:
                raise ConfigError(
                    f"algebraic loop across units {', '.join(remaining)}: each has direct feedthrough from an input "
                    "fed by another; this master does not solve algebraic loops between units"
                )
            order.extend(ready)
            remaining = [name for name in remaining if name not in ready]
        return order

    def source_indices(self, source: str) -> tuple[int, np.ndarray]:
        """(connection, flat indices) of the source variable ``"unit.var"`` — or of all of ``unit.base[k]``.

        All the scalars must lie in one connection (a power bond's port)."""
        unit, _, var = source.partition(".")
        hits = []
        for c, conn in enumerate(self.connections):
            if conn.source_unit != unit:
                continue
            for j, name in enumerate(conn.source_vars):
                match = _STRUCTURED.match(name)
                if name == var or (match and match["base"] == var):
                    hits.append((c, self.slices[c].start + j))
        connections = {c for c, _ in hits}
        if len(connections) != 1:
            raise ConfigError(
                f"power bond port {source!r}: must name output(s) of exactly one connection (unit.var or unit.base "
                f"of a vector), found {len(connections)} connection(s)"
            )
        return hits[0][0], np.array([i for _, i in hits])


def _index(positions: np.ndarray, size: int) -> slice | np.ndarray:
    """``positions`` (ascending) as a slice when they are the contiguous run start…stop (views, no fancy-index
    copies), else as they are; ``slice(None)`` for all of ``size``."""
    if positions.size == size:
        return slice(None)
    if positions.size and positions[-1] - positions[0] + 1 == positions.size:
        return slice(int(positions[0]), int(positions[-1]) + 1)
    return positions


@dataclass
class CouplingState:
    """The time loop's own coupling state; ``copy`` for rollback and checkpoints."""

    current: np.ndarray  # coupling values at tₙ (flat)
    previous: np.ndarray | None  # at tₙ₋₁; None before the first step
    H_prev: float | None  # tₙ − tₙ₋₁ [s]
    applied: np.ndarray  # value last set into each input before a doStep (ramp start of interpolating units)

    def copy(self) -> CouplingState:
        return CouplingState(
            self.current.copy(),
            None if self.previous is None else self.previous.copy(),
            self.H_prev,
            self.applied.copy(),
        )


@dataclass
class BondRecord:
    """What one pass saw at one power bond (see :func:`energy_residuals`); arrays over the bond's scalars."""

    force_applied: tuple[np.ndarray, np.ndarray]  # force set into A at the ramp start and end
    disp_applied: tuple[np.ndarray, np.ndarray]  # displacement set into B at the ramp start and end
    force_seen: list[np.ndarray] = field(default_factory=list)  # B's force: before set, after set, after step
    disp_current: np.ndarray | None = None  # B's displacement input before the set (what B last held)


@dataclass
class PassInfo:
    """Result of one evaluation: new coupling vector, the inputs applied, the bond records."""

    y: np.ndarray
    applied: np.ndarray
    bonds: list[BondRecord]


class Scheme:
    """One evaluation of the macro-step; subclasses fix the order of stepping."""

    def __init__(self, graph: CouplingGraph, config: SchemeConfig):
        self.graph = graph
        self.config = config
        names = list(graph.units)
        order = config.order or tuple(names)
        if sorted(order) != sorted(names):
            raise ConfigError(f"scheme.order = {list(order)!r}: must list each unit once, units are {names!r}")
        self.order = tuple(order)
        self.position = {name: i for i, name in enumerate(self.order)}
        self.stepped: list[str] = []  # units that completed fmi2DoStep in the last pass, in order
        self.primary = self._primary_connections()
        self.interpolating = {name: unit.has_variable("input_hold") for name, unit in graph.units.items()}
        primary = set(self.primary)
        real = [kind == "Real" for kind in graph.kinds]
        want = [
            self.interpolating[conn.target_unit]
            and (
                config.hold == "extrapolate"
                or (config.hold == "interpolate" and (config.iterative or c not in primary))
            )
            for c, conn in enumerate(graph.connections)
        ]
        # input_hold is one parameter per unit: it ramps only if every connected Real input of it wants a ramp
        self.unit_ramps = {}
        for name in graph.units:
            reals = [c for c in graph.inputs[name] if real[c]]
            self.unit_ramps[name] = bool(reals) and all(want[c] for c in reals)
        self.ramps = np.array([self.unit_ramps[conn.target_unit] for conn in graph.connections], dtype=bool)
        # a discrete value is held as it is over the step, whatever the scheme's hold
        self.holds = [
            make_hold(config.hold if real[c] else "zoh", bool(self.ramps[c])) for c in range(len(graph.connections))
        ]
        index = (
            np.concatenate([np.arange(graph.slices[c].start, graph.slices[c].stop) for c in self.primary])
            if self.primary
            else np.zeros(0, dtype=int)
        )
        # the flat positions of the primary data (what an iteration feeds back); within it, the Real part the
        # acceleration and the convergence measure see, and the discrete part (None without one)
        self.primary_index = _index(index, -1)
        discrete = graph.discrete[index]
        self.primary_real = _index(np.flatnonzero(~discrete), index.size)
        self.primary_discrete = np.flatnonzero(discrete) if discrete.any() else None
        self.primary_positions = index
        self.primary_size = int(index.size - discrete.sum())
        strings = graph.strings
        self.in_ports = [graph.units[c.target_unit].port(c.target_vars, strings) for c in graph.connections]
        self.out_ports = [graph.units[c.source_unit].port(c.source_vars, strings) for c in graph.connections]
        self.bonds = [self._bond(b) for b in config.bonds]
        self._bond_force_sources = {self.graph.connections[b[0]].source_unit: i for i, b in enumerate(self.bonds)}
        # per-unit tables, so a pass does no lookups: (connection, slice, port, hold) and (slice, port)
        self._unit_inputs = {
            name: [(c, graph.slices[c], self.in_ports[c], self.holds[c]) for c in graph.inputs[name]]
            for name in graph.units
        }
        self._unit_outputs = {
            name: [(graph.slices[c], self.out_ports[c]) for c in graph.outputs[name]] for name in graph.units
        }
        n = len(graph.connections)
        self._fresh_all, self._fresh_none = [True] * n, [False] * n
        self._units_with_inputs = {name for name in graph.units if graph.inputs[name]}
        # units whose feedthrough outputs are read again after the new inputs (those feeding nothing too, so their
        # recorded outputs are those of the row's time): none for libcosim's order
        inputs_first = config.read_order == "inputs_first"
        self._reread_order = graph.feedthrough_order + graph.recorded_feedthrough if inputs_first else []

    def unit_modes(self) -> dict[str, str]:
        """``input_hold`` value for each unit that has the parameter."""
        return {
            name: ("interpolate" if self.unit_ramps[name] else "zoh") for name, has in self.interpolating.items() if has
        }

    def _primary_connections(self) -> list[int]:
        return list(range(len(self.graph.connections)))

    def _bond(self, bond: PowerBond) -> tuple[int, np.ndarray, int, np.ndarray]:
        f, fi = self.graph.source_indices(bond.force)
        d, di = self.graph.source_indices(bond.displacement)
        cf, cd = self.graph.connections[f], self.graph.connections[d]
        if cf.source_unit != cd.target_unit or cf.target_unit != cd.source_unit:
            raise ConfigError(
                f"power bond ({bond.force}, {bond.displacement}): the force must go B → A and the displacement "
                f"A → B, got {cf.label} and {cd.label}"
            )
        for c, port in ((f, bond.force), (d, bond.displacement)):
            if self.graph.kinds[c] != "Real":
                raise ConfigError(
                    f"power bond ({bond.force}, {bond.displacement}): {port} is {self.graph.kinds[c]}; a power bond "
                    "joins Real connections (force and displacement)"
                )
        if fi.size != di.size:
            raise ConfigError(
                f"power bond ({bond.force}, {bond.displacement}): {fi.size} force but {di.size} displacement scalars"
            )
        return f, fi, d, di

    # -- pieces of a pass -------------------------------------------------------------------------------
    def _set_inputs(self, name, t, H, latest, fresh, state: CouplingState, applied, info_bonds):
        graph = self.graph
        unit = graph.units[name]
        bond = self._bond_force_sources.get(name) if self.bonds else None
        if bond is not None:  # B's force and displacement input as it stands, before the new inputs
            f, fi, d, di = self.bonds[bond]
            info_bonds[bond].disp_current = unit.get(self.in_ports[d])[di - graph.slices[d].start].copy()
            info_bonds[bond].force_seen.append(unit.get(self.out_ports[f])[fi - graph.slices[f].start].copy())
        for c, sl, port, hold in self._unit_inputs[name]:
            if hold.uses_history:
                previous = None if state.previous is None else state.previous[sl]
                hold.value(latest[sl], fresh[c], state.current[sl], previous, H, state.H_prev, port.buffer)
            else:  # ZOH / interpolation: the latest value as it is
                port.buffer[...] = latest[sl]
            unit.set(port)
            applied[sl] = port.buffer
        if bond is not None:
            info_bonds[bond].force_seen.append(unit.get(self.out_ports[f])[fi - graph.slices[f].start].copy())

    def _read_outputs(self, name, y):
        unit = self.graph.units[name]
        for sl, port in self._unit_outputs[name]:
            y[sl] = unit.get(port)

    def _update_feedthrough(self, y, stale_at_step: set[str], info_bonds, done=()):
        """Re-read feedthrough outputs after setting the new inputs (see the module docstring); a unit in ``done``
        takes no input (it has ended the simulation)."""
        graph = self.graph
        if not self._reread_order and not self.bonds:
            return
        changed: set[str] = set()
        for name in self._reread_order:
            sources = {graph.connections[c].source_unit for c in graph.inputs[name]}
            if name in done or (name not in stale_at_step and not (sources & changed)):
                continue
            bond = self._bond_force_sources.get(name)
            if bond is not None:
                info_bonds[bond].force_seen.append(y[self.bonds[bond][1]])  # after its step, before the update
            unit = graph.units[name]
            for c in graph.inputs[name]:
                unit.set(self.in_ports[c], y[graph.slices[c]])
            self._read_outputs(name, y)
            changed.add(name)
        for bond, (_, fi, _, _) in enumerate(self.bonds):
            if len(info_bonds[bond].force_seen) == 2:  # no update: the value after the step is final
                info_bonds[bond].force_seen.append(y[fi])

    def _bond_records(self, applied, state: CouplingState) -> list[BondRecord]:
        records = []
        for f, fi, d, di in self.bonds:
            fa = (state.applied[fi] if self.ramps[f] else applied[fi], applied[fi])
            da = (state.applied[di] if self.ramps[d] else applied[di], applied[di])
            records.append(BondRecord(fa, da))
        return records

    def evaluate(self, t: float, H: float, state: CouplingState, iterate: np.ndarray | None, done=()) -> PassInfo:
        """Take every unit from t to t + H once [s]; ``iterate``: values of the primary data at t + H, or None.

        ``done``: units already at t + H that take neither inputs nor a step, only have their outputs read (one
        that ended the simulation at t + H inside a step the others have not taken yet: master/cosim.py). The
        units that completed their ``fmi2DoStep`` in the pass are in :attr:`stepped`, in order, also when it
        fails."""
        raise NotImplementedError


class JacobiScheme(Scheme):
    """All units step from the same values; outputs are read after every unit has stepped."""

    def evaluate(self, t, H, state, iterate, done=()):
        graph = self.graph
        if iterate is None:
            latest, fresh, stale = state.current, self._fresh_none, self._units_with_inputs
        else:  # Jacobi iterates on every connection: all inputs are the iterate
            latest, fresh, stale = iterate, self._fresh_all, set()
        applied = state.applied.copy()
        info_bonds = [BondRecord((None, None), (None, None)) for _ in self.bonds]
        stepping = [name for name in self.order if name not in done] if done else self.order
        for name in stepping:
            self._set_inputs(name, t, H, latest, fresh, state, applied, info_bonds)
        self.stepped = []
        for name in stepping:
            graph.units[name].step(t, H)
            self.stepped.append(name)
        y = np.empty(graph.size)
        for name in self.order:
            self._read_outputs(name, y)
        self._update_feedthrough(y, stale, info_bonds, done)
        return PassInfo(y, applied, self._merge(info_bonds, applied, state))

    def _merge(self, info_bonds, applied, state):
        if not self.bonds:
            return []
        records = self._bond_records(applied, state)
        for record, seen in zip(records, info_bonds, strict=True):
            record.force_seen, record.disp_current = seen.force_seen, seen.disp_current
        return records


class GaussSeidelScheme(JacobiScheme):
    """Units step in order; each sees the new outputs of those before it (GS₁₂ of docs/theory/coupling.md §1)."""

    def _primary_connections(self):
        """The data fed back: connections into a unit from itself or a unit later in the order."""
        pos = {name: i for i, name in enumerate(self.config.order or tuple(self.graph.units))}
        return [c for c, conn in enumerate(self.graph.connections) if pos[conn.source_unit] >= pos[conn.target_unit]]

    def evaluate(self, t, H, state, iterate, done=()):
        graph = self.graph
        y = state.current.copy()
        fresh = list(self._fresh_none)
        if iterate is not None:
            y[self.primary_index] = iterate
            for c in self.primary:
                fresh[c] = True
        applied = state.applied.copy()
        info_bonds = [BondRecord((None, None), (None, None)) for _ in self.bonds]
        stale = set()
        self.stepped = []
        for name in self.order:
            if name not in done:
                if not all(fresh[c] for c in graph.inputs[name]):
                    stale.add(name)
                self._set_inputs(name, t, H, y, fresh, state, applied, info_bonds)
                graph.units[name].step(t, H)
                self.stepped.append(name)
            self._read_outputs(name, y)
            for c in graph.outputs[name]:
                fresh[c] = True
        self._update_feedthrough(y, stale, info_bonds, done)
        return PassInfo(y, applied, self._merge(info_bonds, applied, state))


def make_scheme(graph: CouplingGraph, config: SchemeConfig) -> Scheme:
    """The scheme a :class:`SchemeConfig` describes, over this graph."""
    return (GaussSeidelScheme if config.kind == "gauss_seidel" else JacobiScheme)(graph, config)


def energy_residuals(record: BondRecord, F_n, F_new, x_n, x_new) -> tuple[float, float]:
    """Energy residuals [J] of the force port and the displacement port of one bond over one step.

    F is the force on A conjugate to A's displacement x (power into A: F·ẋ); B sends F and receives x.
    The exchanged work is taken as the trapezoid W = ½(Fₙ + Fₙ₊₁)·Δx; then (docs/theory/coupling.md §3, Sadjina
    et al. 2017):

    - force port: δE_F = ½(F_a⁰ + F_a¹)·Δx − W, with F_a the force A was given (ramp start/end; both equal for
      a hold) — −½ΔF·Δx for ZOH of the old value;
    - displacement port: B's energy E_B(s, x) has ∂E_B/∂x = −F. B's input goes xₙ (consistent) → c (what B
      held) → a⁰ (ramp start) → a¹ (ramp end, over the step) → xₙ₊₁, and the master reads B's force at
      (sₙ, c), (sₙ, a¹), (sₙ₊₁, a¹); each leg is a trapezoid in x (F at (sₙ, a⁰) by linear interpolation
      between c and a¹ when a⁰ is neither):
      δE_x = −½(Fₙ + F_c)(c − xₙ) − ½(F_c + F_a⁰)(a⁰ − c) − ½(F_a⁰ + F'¹)(a¹ − a⁰) − ½(F'¹ + Fₙ₊₁)(xₙ₊₁ − a¹) + W.

    δE_F + δE_x is the energy the coupling created in the step; summed over steps it equals the drift of the
    total (stored + dissipated) energy — exactly for holds (constant inputs) and F affine in x; with ramps the
    legs over the step are trapezoids in time, good to O(H³) per step.

    >>> import numpy as np
    >>> a = np.array
    >>> r = BondRecord((a([1.0]), a([1.0])), (a([0.0]), a([0.0])), [a([1.0]), a([1.0]), a([0.0])], a([0.0]))
    >>> energy_residuals(r, a([1.0]), a([-1.0]), a([0.0]), a([0.5]))   # ZOH of old values: δE_F = −½ΔF·Δx = 0.5
    (0.5, 0.25)
    """
    dx = x_new - x_n
    W = 0.5 * float((F_n + F_new) @ dx)
    fa0, fa1 = record.force_applied
    dE_F = 0.5 * float((fa0 + fa1) @ dx) - W
    a0, a1 = record.disp_applied
    F_c, F_set, F_end = record.force_seen[0], record.force_seen[1], record.force_seen[-1]
    c = record.disp_current
    if np.array_equal(a0, c):
        F_a0 = F_c
    elif np.array_equal(a0, a1):
        F_a0 = F_set
    else:  # affine in x between (sₙ, c) and (sₙ, a¹), per scalar
        span = a1 - c
        safe = np.where(span != 0, span, 1.0)
        F_a0 = np.where(span != 0, F_c + (F_set - F_c) * (a0 - c) / safe, F_c)
    dE_x = (
        -0.5 * float((F_n + F_c) @ (c - x_n))
        - 0.5 * float((F_c + F_a0) @ (a0 - c))
        - 0.5 * float((F_a0 + F_end) @ (a1 - a0))
        - 0.5 * float((F_end + F_new) @ (x_new - a1))
        + W
    )
    return dE_F, dE_x
