"""The SPH tape-shell (mechanics) unit as a pythonfmu co-simulation slave (docs/design.md §3, §4, §6).

Variables (k = 1 … N, cell k = j·nw + i + 1, docs/design.md §3.1):

- inputs: ``Fx[k]``, ``Fy[k]``, ``Fz[k]`` — force on cell k, global frame [N] (the load at t + H of a step);
  ``kmag[k]`` — optional linearised magnetic torsional stiffness [N·m/rad] (0: none); ``kmag_section[k·nw + m]``
  — optional symmetric spring between cell k and the m-th cell of its cross-section [N·m/rad] (0: none, PEEC's
  ``kmag_section`` with ``kmag_mode = block``); ``theta_ref[k]`` — the θ
  at which the forces were evaluated [rad], read only when ``kmag_reference = input``;
- state outputs (no feedthrough, ``initial="exact"``: the undeformed tape): ``theta[k]`` — rotation of the
  cell's cross-section about x [rad]; ``ux[k]``, ``uy[k]``, ``uz[k]`` — displacement of the cell's material
  centroid [m]; ``von_mises[k]`` [Pa], ``plastic_strain[k]`` [-] — the largest over the cell's particles and
  thickness points; ``max_von_mises`` [Pa]; ``plastic_fraction`` [-]; ``max_plastic_strain`` [-];
  ``strain_energy``, ``plastic_dissipation``, ``kinetic_energy``, ``external_work`` [J]; ``iterations`` of
  the last step [-].

Parameters are listed in ``PARAMETERS`` (``rebcosim fmu params sph``), each with its SI unit.
"""

from __future__ import annotations

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Initial

from ..models.common import CouplingGrid, TapeGeometry, TapeMaterial
from ..models.sph.shell.model import ShellConfig, ShellModel, lattice_shape
from ..models.sph.shell.model import memory_estimate as shell_memory_estimate
from .ports import Parameter
from .slave import COMMON_PARAMETERS, CouplingSlave, refuse_oversized

OUT = Fmi2Causality.output
EXACT = dict(initial=Fmi2Initial.exact, start=0.0)
# defaults are the models' own, so the FMU and the bare model agree unless a parameter is set
_G, _M, _C = TapeGeometry(), TapeMaterial(), ShellConfig()

PARAMETERS = COMMON_PARAMETERS + (
    Parameter("thickness", "real", _G.thickness, "m", "tape thickness", domain="positive"),
    Parameter("clip_length", "real", _G.clip_length, "m", "clipped (fixed) length at each end", domain="nonnegative"),
    Parameter("density", "real", _M.density, "kg/m3", "density of the composite", domain="positive"),
    Parameter("youngs_modulus", "real", _M.youngs_modulus, "Pa", "Young's modulus E", domain="positive"),
    Parameter("shear_modulus", "real", _M.shear_modulus, "Pa", "shear modulus G (ν = E/2G − 1)", domain="positive"),
    Parameter("yield_stress", "real", _M.yield_stress, "Pa", "von Mises yield stress σ_y", domain="positive"),
    Parameter("dx", "real", _C.dx, "m", "particle spacing (250 µm CI, 100 µm production)", domain="positive"),
    Parameter(
        "n_thickness_points",
        "integer",
        _C.n_thickness_points,
        "-",
        "through-thickness points (≥ 5)",
        domain="positive",
    ),
    Parameter(
        "solver",
        "string",
        _C.solver,
        "-",
        "mechanics solver (static, relax or dynamic)",
        choices=("static", "relax", "dynamic"),
    ),
    Parameter("plasticity", "boolean", _C.plasticity, "-", "J2 elastic–perfectly-plastic (false: linear elastic)"),
    Parameter("h_factor", "real", _C.h_factor, "-", "smoothing length h = h_factor·dx", domain="positive"),
    Parameter("kernel", "string", _C.kernel, "-", "SPH kernel", choices=("wendland_c2", "quintic")),
    Parameter("alpha_membrane", "real", _C.alpha_membrane, "-", "membrane hourglass coefficient", domain="nonnegative"),
    Parameter("alpha_bending", "real", _C.alpha_bending, "-", "bending hourglass coefficient", domain="nonnegative"),
    Parameter("rtol", "real", _C.rtol, "-", "relative residual tolerance of the equilibrium", domain="positive"),
    Parameter("max_iter", "integer", _C.max_iter, "-", "Newton iterations per load increment", domain="positive"),
    Parameter(
        "max_load_cuts",
        "integer",
        _C.max_load_cuts,
        "-",
        "halvings of a load increment before the step is discarded",
        domain="nonnegative",
    ),
    Parameter(
        "passage",
        "string",
        _C.passage,
        "-",
        "a static increment that fails every load cut: overdamped = pass the limit point by overdamped steps, then a "
        "static solve (docs/theory/sph.md §5.3); none = discard the step",
        choices=("overdamped", "none"),
    ),
    Parameter("relax_rtol", "real", _C.relax_rtol, "-", "residual tolerance of the relax solver", domain="positive"),
    Parameter(
        "relax_max_steps",
        "integer",
        _C.relax_max_steps,
        "-",
        "relax pseudo-steps per increment",
        domain="positive",
    ),
    Parameter(
        "kmag_reference",
        "string",
        "step_start",
        "-",
        "θ about which the kmag spring acts: step_start = θ at the start of the step (linearly-implicit "
        "interface); input = the theta_ref inputs (iterating masters: the θ last sent to the EM unit)",
        choices=("step_start", "input"),
    ),
)


class SphFmu(CouplingSlave):
    """SPH shell unit (module docstring); each build's entry script sets ``GRID_SHAPE``, ``BUILD_PARAMETERS``."""

    PARAMETERS = PARAMETERS
    description = "rebcosim SPH shell model of the tape's elastic-plastic mechanics (docs/design.md §4)"

    def register_ports(self, n: int) -> None:
        for axis in "xyz":
            self.add_vector(
                f"F{axis}", n, Fmi2Causality.input, f"force on the cell, {axis} component, global frame [N]"
            )
        self.add_vector("kmag", n, Fmi2Causality.input, "linearised magnetic torsional stiffness of the cell [N·m/rad]")
        nw = self.grid_shape[0]
        self.add_vector(
            "kmag_section",
            n * nw,
            Fmi2Causality.input,
            "symmetric cross-section spring: element k·nw + m (0-based) couples cell k with the m-th cell of its "
            "cross-section [N·m/rad] (0: none)",
        )
        self.add_vector("theta_ref", n, Fmi2Causality.input, "θ at which the forces were evaluated [rad]")
        self.add_vector("theta", n, OUT, "rotation of the cell's cross-section about x [rad]", **EXACT)
        for axis in "xyz":
            self.add_vector(f"u{axis}", n, OUT, f"displacement of the cell's centroid, {axis} component [m]", **EXACT)
        self.add_vector("von_mises", n, OUT, "largest von Mises stress over the cell's points [Pa]", **EXACT)
        self.add_vector("plastic_strain", n, OUT, "largest equivalent plastic strain of the cell's points [-]", **EXACT)
        self.add_scalar("max_von_mises", OUT, "largest von Mises stress over all points [Pa]", **EXACT)
        self.add_scalar("plastic_fraction", OUT, "fraction of free particles with plastic strain [-]", **EXACT)
        self.add_scalar("max_plastic_strain", OUT, "largest equivalent plastic strain [-]", **EXACT)
        self.add_scalar("strain_energy", OUT, "stored elastic strain energy [J]", **EXACT)
        self.add_scalar("plastic_dissipation", OUT, "accumulated plastic dissipation [J]", **EXACT)
        self.add_scalar("kinetic_energy", OUT, "kinetic energy (0 for the static solvers) [J]", **EXACT)
        self.add_scalar("external_work", OUT, "accumulated work of the applied forces and the kmag spring [J]", **EXACT)
        self.add_scalar("iterations", OUT, "Newton iterations of the last doStep [-]", **EXACT)

    # ------------------------------------------------------------------ model
    def _parts(self, values: dict):
        def tagged(names, make):
            try:
                return make()
            except ValueError as exc:  # ModelInputError is a ValueError
                raise ValueError(f"parameter(s) {', '.join(names)}: {exc}") from None

        geometry = tagged(
            ["length", "width", "thickness", "clip_length"],
            lambda: TapeGeometry(values["length"], values["width"], values["thickness"], values["clip_length"]),
        )
        material = tagged(
            ["density", "youngs_modulus", "shear_modulus", "yield_stress"],
            lambda: TapeMaterial(
                values["density"], values["youngs_modulus"], values["shear_modulus"], values["yield_stress"]
            ),
        )
        names = [name for name in ShellConfig.__dataclass_fields__ if name in values]  # others keep defaults
        config = tagged(names, lambda: ShellConfig(**{name: values[name] for name in names}))
        nw, nl = self.grid_shape
        grid = CouplingGrid(nw=nw, nl=nl, length=values["length"], width=values["width"])
        return grid, geometry, material, config

    @classmethod
    def check_memory(cls, nw: int, nl: int, values: dict) -> None:
        try:
            geometry = TapeGeometry(values["length"], values["width"], values["thickness"], values["clip_length"])
        except ValueError:
            return  # validate names the bad dimension
        dx, nx, ny = values["dx"], *lattice_shape(geometry, values["dx"])
        estimate = shell_memory_estimate(geometry, dx, values["n_thickness_points"])
        refuse_oversized(f"parameter dx = {dx!r} m", estimate, f"the shell's {nx} × {ny} particles")

    def validate(self, values: dict) -> None:
        self._parts(values)
        self.check_memory(*self.grid_shape, values)

    def create_model(self, values: dict) -> ShellModel:
        grid, geometry, material, config = self._parts(values)
        self.hold = values["input_hold"]
        self.kmag_from_input = values["kmag_reference"] == "input"
        try:
            return ShellModel(grid, geometry=geometry, material=material, config=config)
        except ValueError as exc:
            raise ValueError(f"parameter(s) dx, width, length: {exc}") from None

    def advance(self, t: float, dt: float) -> None:
        forces = np.column_stack([self.view("Fx"), self.view("Fy"), self.view("Fz")])
        kmag = self.view("kmag").copy()
        nw, nl = self.grid_shape
        section = self.view("kmag_section").reshape(nl, nw, nw).copy()
        theta_ref = self.view("theta_ref").copy() if self.kmag_from_input else None
        report = self.model.step(
            t,
            dt,
            forces,
            kmag=kmag if np.any(kmag != 0) else None,
            theta_ref=theta_ref,
            hold=self.hold,
            kmag_section=section if np.any(section != 0) else None,
        )
        self.view("iterations")[0] = report["iterations"]

    def compute_outputs(self) -> None:
        model = self.model
        self.view("theta")[:] = model.theta()
        u = model.cell_displacements()
        for i, axis in enumerate("xyz"):
            self.view(f"u{axis}")[:] = u[:, i]
        self.view("von_mises")[:] = model.cell_von_mises()
        self.view("plastic_strain")[:] = model.cell_plastic_strain()
        for name, value in model.outputs().items():
            self.view(name)[0] = value

    def write_snapshot(self, directory: str, t: float) -> None:
        """VTK XML of the deformed tape with von Mises and plastic strain, plus the ``.pvd`` series (ParaView)."""
        self.model.write_snapshot(directory, t)
