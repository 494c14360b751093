"""Reference outputs of rebcosim: the cases that show a change of structure leaves the behaviour unchanged.

Each case computes a flat dict of arrays through the public entry points (the ``rebcosim run`` command, the
models' classes); tests/test_reference_outputs.py compares it with the copy stored in
tests/data/reference_outputs/<case>.npz.

Cases:

- ``run_quick``, ``run_quick_kmag``, ``run_oscillator``: ``rebcosim run`` of scenarios/quick.toml,
  quick_kmag.toml and oscillator.toml; every dataset of results.h5 (outputs, time, the step table) except the wall
  times, which measure the machine;
- ``peec_seed_cycle``: the PEEC model alone on the seed's field cycle (0 → 1 T → 0 at 1 T/min, α = 18°, θ = 0) on
  a 6 × 24 grid, the magnetic moment and torque after every 10 s macro-step and the loop currents at the end;
- ``shell_torsion``: ``ShellModel`` on a 4 × 9 cell tape twisted by opposite edge loads into the plastic range
  (θ per cell, the scalar outputs after each step, the state at the end);
- ``solid_patch_3d``: the 3-D TLSPH patch test (a linear displacement field on a 7³ lattice): deformation
  gradient and forces;
- ``solid_cantilever``: the edgewise plane-stress TLSPH cantilever (H/dx = 8) under a parabolic tip shear: the
  displacement field.

Arrays of more than :data:`FULL_SIZE` elements are stored as every k-th element of the flattened array (the last
included) beside the SHA-256 of the whole array, so the files stay small and a bit-identical comparison still covers
every value.

Regenerate with ``python tests/reference_outputs.py [CASE ...]`` only when a change alters the behaviour on
purpose (a model, a solver, a scenario or a default changed its results), in the commit that makes that change, and
say so in its message; never to make a failing comparison pass after a change that was meant to keep the
behaviour. Each file records the machine and libraries it was made with (:func:`fingerprint`).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "reference_outputs"
FULL_SIZE = 500  #: arrays up to this many elements are stored whole; of a larger one, about this many


# ----------------------------------------------------------------------------------------- rebcosim run
def _run(scenario: str) -> dict[str, np.ndarray]:
    """``rebcosim run scenarios/<scenario> --quiet`` in a fresh folder; the datasets of its results.h5."""
    import h5py

    from rebcosim.master.cli import main

    with tempfile.TemporaryDirectory(prefix="rebcosim-reference-") as tmp:
        status = main(["run", str(ROOT / "scenarios" / scenario), "--out", tmp, "--quiet"])
        if status != 0:
            raise RuntimeError(f"rebcosim run {scenario} exited {status}")
        out = {}
        with h5py.File(Path(tmp) / "results.h5", "r") as f:

            def keep(name, obj):
                if isinstance(obj, h5py.Dataset) and "wall" not in name.split("/")[-1] and "/wall/" not in name:
                    out[name] = np.asarray(obj[()])

            f.visititems(keep)
    return out


def run_quick():
    return _run("quick.toml")


def run_quick_kmag():
    return _run("quick_kmag.toml")


def run_oscillator():
    return _run("oscillator.toml")


# ----------------------------------------------------------------------------------------- models
def peec_seed_cycle():
    from rebcosim.models.common import CouplingGrid
    from rebcosim.models.peec import FieldHistory, PeecConfig, PeecModel

    field = FieldHistory.seed_cycle(1.0, 1 / 60, np.deg2rad(18))
    model = PeecModel(CouplingGrid(nw=6, nl=24, length=45e-3, width=4e-3), PeecConfig(field=field))
    theta = np.zeros(model.grid.n_cells)
    moment, torque = [], []
    while model.t < 120.0 - 1e-9:
        model.step(model.t, 10.0, theta)
        out = model.outputs(theta)
        moment.append(out["magnetisation"])
        torque.append(out["torque"])
    return {
        "moment": np.array(moment),
        "torque": np.array(torque),
        "loop_currents": model.current.copy(),
        "cell_forces": model.cell_forces(theta),
    }


def shell_torsion():
    from rebcosim.models.common import CouplingGrid, TapeGeometry
    from rebcosim.models.sph import ShellConfig, ShellModel

    grid = CouplingGrid(nw=4, nl=9, length=9e-3, width=2e-3)
    geometry = TapeGeometry(length=9e-3, width=2e-3, thickness=50e-6, clip_length=2e-3)
    model = ShellModel(grid, geometry=geometry, config=ShellConfig(dx=0.25e-3))
    i, _ = grid.cell_ij(np.arange(grid.n_cells))
    theta, scalars = [], []
    for k, line_load in enumerate((50.0, 150.0, 250.0, 300.0)):  # N/m on the two edge rows: past first yield
        f = np.zeros((grid.n_cells, 3))
        f[i == 0, 2] = -line_load * grid.hx
        f[i == grid.nw - 1, 2] = line_load * grid.hx
        model.step(float(k), 1.0, f)
        theta.append(model.theta())
        scalars.append(list(model.outputs().values()))
    out = {"theta": np.array(theta), "outputs": np.array(scalars), "cell_displacements": model.cell_displacements()}
    out.update({f"state/{key}": np.asarray(value) for key, value in model.get_state().items()})
    return out


def _elastic():
    from rebcosim.models.common import TapeMaterial

    e, nu = 1e9, 0.3
    return TapeMaterial(density=1000.0, youngs_modulus=e, shear_modulus=e / (2 * (1 + nu)), yield_stress=np.inf)


def _lattice(counts, dx, origin=None):
    origin = np.zeros(len(counts)) if origin is None else np.asarray(origin, dtype=float)
    axes = [origin[k] + (np.arange(n) + 0.5) * dx for k, n in enumerate(counts)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(counts))


def solid_patch_3d():
    from rebcosim.models.sph.solid.tlsph import TLSPHSolid

    dx = 0.1
    x = _lattice([7, 7, 7], dx)
    body = TLSPHSolid(x, dx, _elastic(), stress="svk")
    a = np.random.default_rng(0).normal(size=(3, 3)) * 1e-3
    forces = body.evaluate(x @ a.T)
    return {"deformation_gradient": np.asarray(body.deformation_gradient).copy(), "forces": np.asarray(forces)}


def solid_cantilever():
    from rebcosim.models.sph.core.boundary import Boundary
    from rebcosim.models.sph.solid.tlsph import TLSPHSolid
    from rebcosim.models.sph.solvers.static import StaticSolver

    height, length, load, ny, clamp = 1.0, 10.0, 1.0, 8, 3
    dx = height / ny
    x = _lattice([int(round(length / dx)) + clamp, ny], dx, origin=[-clamp * dx, -height / 2])
    body = TLSPHSolid(x, dx, _elastic(), plane="stress")
    bc = Boundary(body.n, 2)
    bc.fix(x[:, 0] < 0)
    tip = np.flatnonzero(np.isclose(x[:, 0], x[:, 0].max()))
    shear = height**2 / 4 - x[tip, 1] ** 2
    bc.add_force(tip, -load * (shear / shear.sum())[:, None], components=[1])
    StaticSolver(body, bc).solve()
    return {"displacement": np.asarray(body.u).copy()}


CASES = {
    "run_quick": run_quick,
    "run_quick_kmag": run_quick_kmag,
    "run_oscillator": run_oscillator,
    "peec_seed_cycle": peec_seed_cycle,
    "shell_torsion": shell_torsion,
    "solid_patch_3d": solid_patch_3d,
    "solid_cantilever": solid_cantilever,
}


# ----------------------------------------------------------------------------------------- storage
def fingerprint() -> dict[str, str]:
    """What decides the bits of a floating-point result besides the code: CPU, libraries and their kernels."""
    import numba
    import scipy
    from threadpoolctl import threadpool_info

    cpu = platform.processor()
    try:
        cpu = next(
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        )
    except (OSError, StopIteration):
        pass
    blas = sorted(
        f"{p.get('internal_api')} {p.get('version')} {p.get('architecture', '')}".strip()
        for p in threadpool_info()
        if p.get("user_api") == "blas"
    )
    return {
        "machine": platform.machine(),
        "cpu": cpu,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "blas": "; ".join(blas),
    }


def digest(array: np.ndarray) -> str:
    """SHA-256 of an array's dtype, shape and bytes."""
    array = np.ascontiguousarray(array)
    h = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
    h.update(array.tobytes())
    return h.hexdigest()


def kept(size: int) -> np.ndarray:
    """Flat indices stored of an array of ``size`` > :data:`FULL_SIZE` elements: every k-th, and the last."""
    return np.unique(np.r_[np.arange(0, size, -(-size // FULL_SIZE)), size - 1])


def stored_view(array: np.ndarray) -> np.ndarray:
    """The part of ``array`` a reference file keeps: all of it, or the flat elements :func:`kept` names."""
    array = np.asarray(array)
    if array.size <= FULL_SIZE:
        return array
    return array.reshape(-1)[kept(array.size)]


def save(case: str, values: dict[str, np.ndarray]) -> Path:
    DATA.mkdir(parents=True, exist_ok=True)
    meta = {"fingerprint": fingerprint(), "digests": {k: digest(v) for k, v in values.items()}}
    arrays = {f"v:{k}": stored_view(v) for k, v in values.items()}
    path = DATA / f"{case}.npz"
    np.savez_compressed(path, meta=np.array(json.dumps(meta, sort_keys=True)), **arrays)
    return path


def load(case: str) -> tuple[dict, dict[str, np.ndarray]]:
    """(meta, stored arrays) of a reference file."""
    with np.load(DATA / f"{case}.npz") as z:
        meta = json.loads(str(z["meta"]))
        arrays = {k[2:]: z[k] for k in z.files if k.startswith("v:")}
    return meta, arrays


def main(argv: list[str]) -> int:
    names = argv or list(CASES)
    unknown = sorted(set(names) - set(CASES))
    if unknown:
        print(f"unknown case(s) {unknown}; cases: {', '.join(CASES)}", file=sys.stderr)
        return 2
    for name in names:
        path = save(name, CASES[name]())
        print(f"wrote {path.relative_to(ROOT)} ({path.stat().st_size / 1024:.0f} KiB)")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("MPLBACKEND", "Agg")
    raise SystemExit(main(sys.argv[1:]))
