"""The PEEC (screening-current) unit as a pythonfmu co-simulation slave (docs/design.md §3, §5, §6).

Variables (k = 1 … N, cell k = j·nw + i + 1, docs/design.md §3.1):

- inputs: ``theta[k]`` — rotation of cell k's cross-section about x [rad];
- feedthrough outputs, computed in the getter from the θ set last: ``Fx[k]``, ``Fy[k]``, ``Fz[k]`` — Lorentz
  force on cell k, global frame [N]; ``kmag[k]`` — −∂τ_k/∂θ_k [N·m/rad]; ``theta_ref[k]`` — the θ those were
  evaluated at (an echo of the input, for ``sph.theta_ref`` when the kmag interface is iterated);
  ``torque`` [N·m]; ``mx``, ``my``, ``mz`` — magnetic moment [A·m²];
- state outputs: ``I[k]`` — loop currents [A]; ``B`` — applied field [T]; ``loss_power`` [W];
  ``magnetic_energy``, ``dissipated_energy``, ``source_work``, ``numerical_dissipation`` [J];
  ``max_k_over_kc`` [-]; ``substeps``, ``newton_iterations`` of the last step [-].

Parameters are listed in ``PARAMETERS`` (``rebcosim fmu params peec``), each with its SI unit.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Initial

from ..models.common import CouplingGrid, PowerLaw
from ..models.peec import ConstantCriticalCurrent, FieldHistory, KimCriticalCurrent, PeecConfig, PeecModel
from ..models.peec import forces as peec_forces
from ..models.peec.loops import build_bars
from ..models.peec.model import memory_estimate as peec_memory_estimate
from .ports import Parameter
from .slave import COMMON_PARAMETERS, CouplingSlave, refuse_oversized

OUT = Fmi2Causality.output
# defaults are the models' own, so the FMU and the bare model agree unless a parameter is set
_PC = {f.name: f.default for f in dataclasses.fields(PeecConfig)}
_LAW, _KC = PowerLaw(), KimCriticalCurrent.preset("4.2K")

PARAMETERS = COMMON_PARAMETERS + (
    Parameter("ec", "real", _LAW.ec, "V/m", "power-law electric-field criterion Ec", domain="positive"),
    Parameter("n", "real", _LAW.n, "-", "power-law exponent n (E = Ec (|K|/Kc)^n)", domain="positive"),
    Parameter(
        "kc_model",
        "string",
        "4.2K",
        "-",
        "critical-current law: the 4.2K or 77K anisotropic-Kim preset (docs/theory/peec.md §4), kim with kc0, kc_b0, "
        "kc_alpha, kc_k, or constant = kc0",
        choices=("4.2K", "77K", "kim", "constant"),
    ),
    Parameter("kc0", "real", _KC.kc0, "A/m", "sheet critical current at zero field (kim, constant)", domain="positive"),
    Parameter("kc_b0", "real", _KC.b0, "T", "Kim field B0 (kim)", domain="positive"),
    Parameter("kc_alpha", "real", _KC.alpha, "-", "Kim exponent (kim)", domain="nonnegative"),
    Parameter("kc_k", "real", _KC.k, "-", "anisotropy factor on the parallel field (kim)", domain="nonnegative"),
    Parameter(
        "field_shape",
        "string",
        "seed_cycle",
        "-",
        "applied-field history: seed_cycle = 0 → field_peak → 0 at ±field_rate; ramp = 0 → field_peak at "
        "field_rate, then held; table = field_table",
        choices=("seed_cycle", "ramp", "table"),
    ),
    Parameter("field_peak", "real", 5.0, "T", "peak applied field (seed_cycle, ramp)"),
    Parameter("field_rate", "real", 1.0 / 60.0, "T/s", "ramp rate (seed_cycle, ramp)", domain="positive"),
    Parameter("field_angle", "real", float(np.deg2rad(18.0)), "rad", "field angle α to the tape width direction"),
    Parameter(
        "field_table",
        "string",
        "0:0, 120:2",
        "s:T",
        "piecewise-linear table 'time:field, time:field, ...' with increasing times (field_shape = table)",
    ),
    Parameter("dt_max", "real", _PC["dt_max"], "s", "longest internal substep", domain="positive"),
    Parameter(
        "dt_min",
        "real",
        _PC["dt_min"],
        "s",
        "shortest substep before the step is discarded",
        domain="positive",
    ),
    Parameter(
        "current_change",
        "real",
        _PC["current_change"],
        "-",
        "target max Δ|K|/Kc per substep",
        domain="positive",
    ),
    Parameter(
        "flux_step",
        "real",
        _PC["flux_step"],
        "-",
        "first substep after a rate change: ΔB⊥ ≤ this·B_d",
        domain="positive",
    ),
    Parameter("self_field", "boolean", _PC["self_field"], "-", "include the normal self-field in Kc and in the forces"),
    Parameter(
        "newton_tol",
        "real",
        _PC["newton_tol"],
        "-",
        "Newton tolerance / current scale",
        domain="positive",
    ),
    Parameter(
        "max_newton",
        "integer",
        _PC["max_newton"],
        "-",
        "Newton iterations before a substep is cut",
        domain="positive",
    ),
    Parameter(
        "kmag_mode",
        "string",
        "cell",
        "-",
        "kmag output: cell = −∂τ_k/∂θ_k; section = against rotating the whole cross-section; dominant = "
        "Σ_j |∂τ_k/∂θ_j| (absolute row sum: a spring that keeps the coupled iteration contracting); block = the "
        "cross-section blocks of the stiffness matrix in kmag_section, and in kmag the absolute row sum of the rest",
        choices=("cell", "section", "dominant", "block"),
    ),
    Parameter(
        "inductance_cache_dir",
        "string",
        "",
        "-",
        "folder for the on-disk cache of L (empty: a folder beside this code version's stable copy; none: no cache)",
    ),
)


def parse_field_table(text: str) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] and fields [T] from ``"t:B, t:B, ..."``.

    >>> parse_field_table("0:0, 120:2")
    (array([  0., 120.]), array([0., 2.]))
    """
    times, values = [], []
    for item in text.replace(";", ",").split(","):
        if not item.strip():
            continue
        t, sep, b = item.partition(":")
        try:
            if not sep:
                raise ValueError
            times.append(float(t))
            values.append(float(b))
        except ValueError:
            raise ValueError(
                f"parameter field_table = {text!r}: write 'time:field, ...' [s:T], bad item {item!r}"
            ) from None
    if not times:
        raise ValueError(f"parameter field_table = {text!r}: needs at least one 'time:field' pair [s:T]")
    return np.array(times), np.array(values)


def _inductance_cache(setting: str) -> str | None:
    """Where L is cached on disk: the setting, none, or — by default — beside the code that computes it, so a new
    code version never reads an L computed by an old one (building L takes seconds at 20 × 90)."""
    if setting.lower() == "none":
        return None
    if setting:
        return setting
    if __name__.startswith("rebcosim."):  # the installed package, not an FMU's bundle: in-process cache only
        return None
    package_dir = Path(__file__).resolve().parents[1]  # <bundle>/ (or the installed rebcosim/)
    return str(package_dir.parent / f"{package_dir.name}.inductance")


class PeecFmu(CouplingSlave):
    """PEEC unit (module docstring). The entry script of each build sets ``GRID_SHAPE`` and ``BUILD_PARAMETERS``."""

    PARAMETERS = PARAMETERS
    description = "rebcosim PEEC screening-current model of a REBCO tape (docs/design.md §5)"
    #: length of the last doStep [s]: the macro-step over which kmag_mode = block takes the currents' response
    last_dt: float | None = None

    def register_ports(self, n: int) -> None:
        self.add_vector("theta", n, Fmi2Causality.input, "rotation of the cell's cross-section about x [rad]")
        for axis in "xyz":
            self.add_vector(f"F{axis}", n, OUT, f"Lorentz force on the cell, {axis} component, global frame [N]")
        self.add_vector("kmag", n, OUT, "magnetic torsional stiffness −∂τ_k/∂θ_k [N·m/rad]")
        nw = self.grid_shape[0]
        self.add_vector(
            "kmag_section",
            n * nw,
            OUT,
            "with kmag_mode = block: element k·nw + m (k, m 0-based) is P_kj, j the m-th cell of k's cross-section, "
            "P the symmetric positive semi-definite part of the cross-section block of −∂τ/∂θ [N·m/rad]; else 0",
        )
        self.add_vector(
            "theta_ref", n, OUT, "the θ at which F and kmag were evaluated (= the θ input) [rad]; feeds sph.theta_ref"
        )
        self.add_scalar("torque", OUT, "total Lorentz torque about the tape axis x [N·m]")
        for axis in "xyz":
            self.add_scalar(f"m{axis}", OUT, f"magnetic moment of the screening currents, {axis} component [A·m²]")
        exact = dict(initial=Fmi2Initial.exact, start=0.0)
        self.add_vector("I", n, OUT, "loop current of the cell [A]", **exact)
        self.add_scalar("B", OUT, "applied field magnitude B(t) [T]")
        self.add_scalar("loss_power", OUT, "power-law loss power of the present currents [W]")
        self.add_scalar("magnetic_energy", OUT, "stored energy ½ Iᵀ L I [J]", **exact)
        self.add_scalar("dissipated_energy", OUT, "accumulated power-law dissipation [J]", **exact)
        self.add_scalar("source_work", OUT, "accumulated work of field and rotations on the currents [J]", **exact)
        self.add_scalar("numerical_dissipation", OUT, "accumulated implicit-Euler dissipation ½ΔIᵀLΔI [J]", **exact)
        self.add_scalar("max_k_over_kc", OUT, "max |K|/Kc over the bars [-]", **exact)
        self.add_scalar("substeps", OUT, "internal substeps of the last doStep [-]", **exact)
        self.add_scalar("newton_iterations", OUT, "Newton iterations of the last doStep [-]", **exact)

    def output_dependencies(self):
        stencil = self._stencil()
        deps = {name: ("theta", stencil) for name in ("Fx", "Fy", "Fz", "kmag")}
        nw = self.grid_shape[0]
        deps["kmag_section"] = ("theta", [stencil[e // nw] for e in range(len(stencil) * nw)])
        deps["theta_ref"] = ("theta", "elementwise")
        deps.update({name: ("theta", "all") for name in ("torque", "mx", "my", "mz")})
        return deps

    def _stencil(self) -> list[np.ndarray]:
        """Cells whose θ enters cell k's force: θ reaches the bars as the mean of their loops, and each bar's
        force is spread onto two cells (models/peec/forces.py), so F_k depends on the loops of the bars spread to k."""
        nw, nl = self.grid_shape
        bars = build_bars(CouplingGrid(nw=nw, nl=nl, length=1.0, width=1.0))
        deps: list[set] = [set() for _ in range(nw * nl)]
        for cells, loops in zip(bars.cells, bars.loops, strict=False):
            for cell in cells:
                deps[cell].update(int(loop) for loop in loops if loop >= 0)
        return [np.array(sorted(d), dtype=int) for d in deps]

    # ------------------------------------------------------------------ model
    @classmethod
    def check_memory(cls, nw: int, nl: int, values: dict) -> None:
        what = f"the PEEC model's dense {nw * nl} × {nw * nl} matrices"
        refuse_oversized(f"grid = {nw}x{nl}", peec_memory_estimate(nw, nl), what)

    def validate(self, values: dict) -> None:
        self.check_memory(*self.grid_shape, values)
        self._config(values, t0=0.0)

    def _grid(self, values: dict) -> CouplingGrid:
        nw, nl = self.grid_shape
        return CouplingGrid(nw=nw, nl=nl, length=values["length"], width=values["width"])

    def _config(self, values: dict, t0: float) -> PeecConfig:
        def tagged(names, make):
            try:
                return make()
            except ValueError as exc:  # ModelInputError is a ValueError
                raise ValueError(f"parameter(s) {', '.join(names)}: {exc}") from None

        shape = values["field_shape"]
        peak, rate, angle = values["field_peak"], values["field_rate"], values["field_angle"]
        if shape == "seed_cycle":
            field = tagged(
                ["field_peak", "field_rate", "field_angle"], lambda: FieldHistory.seed_cycle(peak, rate, angle)
            )
        elif shape == "ramp":
            if peak == 0:
                raise ValueError("parameter field_peak = 0.0: a ramp needs a non-zero peak [T]")
            field = tagged(
                ["field_peak", "field_rate", "field_angle"],
                lambda: FieldHistory.ramp(peak, abs(peak) / rate, angle, start=t0),
            )
        else:
            times, fields = parse_field_table(values["field_table"])
            field = tagged(["field_table", "field_angle"], lambda: FieldHistory.table(times, fields, angle))
        model = values["kc_model"]
        if model in ("4.2K", "77K"):
            kc = KimCriticalCurrent.preset(model)
        elif model == "kim":
            names = ["kc0", "kc_b0", "kc_alpha", "kc_k"]
            kc = tagged(names, lambda: KimCriticalCurrent(*(values[n] for n in names)))
        else:
            kc = tagged(["kc0"], lambda: ConstantCriticalCurrent(values["kc0"]))
        law = tagged(["ec", "n"], lambda: PowerLaw(ec=values["ec"], n=values["n"]))
        names = ["dt_max", "dt_min", "current_change", "flux_step", "newton_tol", "max_newton"]
        return tagged(
            names,
            lambda: PeecConfig(
                field=field,
                critical_current=kc,
                power_law=law,
                dt_max=values["dt_max"],
                dt_min=values["dt_min"],
                current_change=values["current_change"],
                flux_step=values["flux_step"],
                self_field=values["self_field"],
                newton_tol=values["newton_tol"],
                max_newton=values["max_newton"],
                t0=t0,
                cache_dir=_inductance_cache(values["inductance_cache_dir"]),
            ),
        )

    def create_model(self, values: dict) -> PeecModel:
        grid = self._grid(values)
        self.hold = values["input_hold"]
        self.kmag_mode = values["kmag_mode"]
        return PeecModel(grid, self._config(values, t0=self.t))

    def capture_state(self) -> dict:
        state = super().capture_state()
        state["last_dt"] = np.nan if self.last_dt is None else self.last_dt
        return state

    def restore_state(self, state: dict) -> None:
        super().restore_state(state)
        last = float(state.get("last_dt", np.nan))
        self.last_dt = last if np.isfinite(last) else None

    def advance(self, t: float, dt: float) -> None:
        report = self.model.step(t, dt, self.view("theta").copy(), hold=self.hold)
        self.last_dt = float(dt)
        self.view("substeps")[0] = report.substeps
        self.view("newton_iterations")[0] = report.newton_iterations

    def compute_outputs(self) -> None:
        model, theta = self.model, self.view("theta").copy()
        forces = model.cell_forces(theta)
        self.view("theta_ref")[:] = theta
        self.view("Fx")[:] = forces[:, 0]
        self.view("Fy")[:] = forces[:, 1]
        self.view("Fz")[:] = forces[:, 2]
        current = model.current
        if not np.any(current):  # kmag is linear in the currents (models/peec/forces.py): 0 exactly, no L⁻¹ yet
            self.view("kmag")[:] = 0.0
            self.view("kmag_section")[:] = 0.0
        elif self.kmag_mode == "block":
            blocks, rest = peec_forces.section_split(model.stiffness_matrix(theta, dt=self.last_dt), model.grid.nw)
            self.view("kmag")[:] = rest
            self.view("kmag_section")[:] = blocks.ravel()
        else:
            self.view("kmag")[:] = model.kmag(theta, mode=self.kmag_mode)
            self.view("kmag_section")[:] = 0.0
        positions = peec_forces.cell_positions(model.system, theta)
        self.view("torque")[0] = float(peec_forces.torques(positions, forces).sum())
        m = model.magnetisation(theta)
        for axis, value in zip("xyz", m, strict=False):
            self.view(f"m{axis}")[0] = value
        self.view("I")[:] = current
        self.view("B")[0] = float(model.config.field.b(model.t))
        self.view("loss_power")[0] = model.loss_power()
        self.view("magnetic_energy")[0] = model.magnetic_energy()
        state = model.get_state()
        self.view("dissipated_energy")[0] = float(state["dissipated"])
        self.view("source_work")[0] = float(state["source_work"])
        self.view("numerical_dissipation")[0] = float(state["numerical"])
        self.view("max_k_over_kc")[0] = model.max_k_over_kc()

    def write_snapshot(self, directory: str, t: float) -> None:
        """``peec_<count>.npz``: t [s], θ [rad], loop currents [A], cell forces [N], cell centroids [m]."""
        theta = self.view("theta").copy()
        np.savez(
            os.path.join(directory, f"peec_{self.snapshot_count:06d}.npz"),
            t=t,
            theta=theta,
            loop_currents=self.model.current,
            forces=self.model.cell_forces(theta),
            centroids=self.model.grid.centroids(),
        )
