"""Measure the coupled PEEC → shell map at a checkpoint of a run: smoothness of each map and the Jacobian's spectrum.

The measurement behind docs/seed-comparison.md, "The 4 T wall". It restores both FMUs from the newest checkpoint
of a run folder (as ``rebcosim resume`` does) and, for the next macro-step [t, t + H]:

- ``--peec``: evaluates PEEC alone at θ = u₀ + δ·e for δ = ±1e-7 … 1e-2 rad along the uniform turn and along the
  residual mode, and prints the second difference F(+δ) − 2F(0) + F(−δ) (∝ δ² for a smooth map; a noise floor or a
  kink shows as a plateau) and the substep count;
- ``--shell``: evaluates the shell alone at the forces F₀ + s·ΔF (kmag and θ_ref held), ΔF = the change of the
  forces over one plain pass, and prints the same for θ;
- ``--arnoldi M``: M Arnoldi steps on J = ∂G/∂u, G = one Gauss–Seidel pass PEEC → shell (finite-difference
  products at δ = 1e-6 rad), started from the residual G(u₀) − u₀; prints the largest Ritz values (eigenvalue
  estimates of J: |λ| > 1 is a mode the plain iteration amplifies) and where the leading mode peaks.

u₀ is the checkpoint's θ. ``--kmag-mode`` sets the PEEC unit's ``kmag_mode`` in the restored state (FMU states
carry their parameters, so the scenario's value alone would not reach a restored unit).

Example (docs/seed-comparison.md, "The 4 T wall": a section-spring run to 240 s, then the step 240 → 243 s)::

    rebcosim run scenarios/paper.toml --out results/wall --checkpoint-every 1 --set experiment.stop=240 \\
      --set units.peec.grid=10x45 --set units.sph.grid=10x45 --set "units.sph.parameters.dx=250 um" \\
      --set units.peec.parameters.kmag_mode=section --set scheme.convergence.abs_tol=1e-4 \\
      --set scheme.convergence.rel_tol=1e-3
    python docs/coupled_jacobian.py results/wall --H 3 --peec --shell --arnoldi 15
    python docs/coupled_jacobian.py results/wall --H 3 --arnoldi 15 --kmag-mode dominant
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rebcosim.fmus.ports import state_from_bytes, state_to_bytes
from rebcosim.master.checkpoint import latest_checkpoint
from rebcosim.master.runner import SCENARIO_COPY, build_simulation
from rebcosim.master.scenario import load_scenario


class CoupledMaps:
    """Both units restored at a checkpoint; PEEC, shell and the whole Gauss–Seidel pass as functions of θ [rad]."""

    def __init__(self, run_dir: Path, H: float, kmag_mode: str | None = None):
        resolved = load_scenario(run_dir / SCENARIO_COPY)
        self.sim = sim = build_simulation(resolved, [], None)
        _, data = latest_checkpoint(run_dir)
        checkpoint = data["driver"]
        for name, blob in checkpoint["units"].items():
            state = state_from_bytes(blob)
            if "snapshot_dir" in state["other"]:
                state["other"]["snapshot_dir"] = ""  # never write into the probed run's snapshot series
            if name == "peec" and kmag_mode is not None:
                state["other"]["kmag_mode"] = kmag_mode
            checkpoint["units"][name] = state_to_bytes(state)
        sim.initialize(resolved.model.experiment.start, resolved.model.experiment.stop)
        sim.restore(checkpoint)
        self.states = sim._get_states()
        self.t, self.H = sim.t, H
        self.primary = sim.scheme.primary_index
        self.y0 = sim.state.current.copy()
        labels = {c.label: s for c, s in zip(sim.graph.connections, sim.graph.slices, strict=True)}
        self.forces = np.concatenate([np.arange(s.start, s.stop) for k, s in labels.items() if k.startswith("peec.F")])

    def _step(self, unit: str, y: np.ndarray) -> np.ndarray:
        sim = self.sim
        fresh = [True] * len(sim.graph.connections)
        sim.scheme._set_inputs(unit, self.t, self.H, y, fresh, sim.state, sim.state.applied.copy(), [])
        sim.graph.units[unit].step(self.t, self.H)
        sim.scheme._read_outputs(unit, y)
        return y

    def peec(self, u: np.ndarray) -> np.ndarray:
        """The coupling vector after PEEC's step at θ = u (its forces, kmag, θ_ref)."""
        self.sim._set_states(self.states)
        y = self.y0.copy()
        y[self.primary] = u
        return self._step("peec", y)

    def shell(self, y: np.ndarray) -> np.ndarray:
        """θ after the shell's step fed with the PEEC outputs in y."""
        self.sim._set_states(self.states)
        return self._step("sph", y.copy())[self.primary].copy()

    def passes(self, u: np.ndarray) -> np.ndarray:
        """θ after one Gauss–Seidel pass PEEC → shell from θ = u."""
        return self.shell(self.peec(u))

    def value(self, unit: str, name: str):
        return self.sim.graph.units[unit].get_value(name)


def _second_differences(label, f, base, direction, scales):
    f0 = f(base)
    for s in scales:
        fp, fm = f(base + s * direction), f(base - s * direction)
        first, second = np.abs(fp - f0).max(), np.abs(fp - 2 * f0 + fm).max()
        print(f"{label} {s:8.0e}: max|f(+)−f(0)| {first:.3e}  2nd difference {second:.3e}")


def arnoldi(maps: CoupledMaps, u0: np.ndarray, steps: int, delta: float = 1e-6) -> None:
    g0 = maps.passes(u0)
    r0 = g0 - u0
    n = u0.size
    V, Hm = np.zeros((n, steps + 1)), np.zeros((steps + 1, steps))
    V[:, 0] = r0 / np.linalg.norm(r0)
    for j in range(steps):
        w = (maps.passes(u0 + delta * V[:, j]) - g0) / delta
        for _ in range(2):  # Gram–Schmidt, twice
            for i in range(j + 1):
                c = V[:, i] @ w
                Hm[i, j] += c
                w -= c * V[:, i]
        Hm[j + 1, j] = np.linalg.norm(w)
        V[:, j + 1] = w / Hm[j + 1, j]
        ritz = np.linalg.eigvals(Hm[: j + 1, : j + 1])
        print(f"k = {j + 1:2d}: largest Ritz values {np.round(ritz[np.argsort(-np.abs(ritz))][:4], 3)}")
    lam, Y = np.linalg.eig(Hm[:steps, :steps])
    q = int(np.argmax(np.abs(lam)))
    mode = np.real(V[:, :steps] @ Y[:, q])
    k = int(np.argmax(np.abs(mode)))
    print(f"leading λ = {lam[q]:.3f}: its mode peaks at cell k = {k} (0-based, k = j·nw + i)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--H", type=float, default=12.0, help="macro-step to probe [s]")
    parser.add_argument("--peec", action="store_true")
    parser.add_argument("--shell", action="store_true")
    parser.add_argument("--arnoldi", type=int, default=0, metavar="M")
    parser.add_argument("--kmag-mode", default=None)
    args = parser.parse_args(argv)
    maps = CoupledMaps(args.run_dir, args.H, args.kmag_mode)
    u0 = maps.y0[maps.primary].copy()
    y0 = maps.peec(u0)
    g0 = maps.shell(y0)
    print(f"t = {maps.t:g} s, H = {args.H:g} s: plain-pass residual max|G(u₀) − u₀| = {np.abs(g0 - u0).max():.3e} rad")
    if args.peec:
        scales = [1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2]
        for name, e in (("uniform", np.ones_like(u0)), ("residual", (g0 - u0) / np.abs(g0 - u0).max())):
            _second_differences(f"PEEC F, {name}", lambda u: maps.peec(u)[maps.forces], u0, e, scales)
    if args.shell:
        d_force = np.zeros_like(y0)
        d_force[maps.forces] = y0[maps.forces] - maps.y0[maps.forces]
        _second_differences("shell θ, ΔF", maps.shell, y0, d_force, [1e-6, 1e-4, 1e-2, 1.0])
    if args.arnoldi:
        arnoldi(maps, u0, args.arnoldi)
    maps.sim.terminate()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
