"""The two-mass oscillator as a CoSimulation (docs/theory/coupling.md §1): units, wiring, trajectories.

Shared by the master's tests and the stability study: ``oscillator(fmus, kind=..., hold=..., H=...)`` wires
the ``mass`` unit (S1) and the ``coupled`` unit (S2) built by :func:`rebcosim.master.oscillator_units.build_test_fmu`
with the parameter names of :func:`rebcosim.master.oscillator_units.analytic.amplification`.
"""

from __future__ import annotations

import numpy as np

from rebcosim.master.config import (
    AccelerationConfig,
    Connection,
    ConvergenceConfig,
    PowerBond,
    SchemeConfig,
    StepConfig,
)
from rebcosim.master.cosim import CoSimulation
from rebcosim.master.units import Unit

# S2 → S1: the coupling force; S1 → S2: displacement and velocity of mass 1
CONNECTIONS = [Connection("s2", ("F",), "s1", ("F",)), Connection("s1", ("x", "v"), "s2", ("x1", "v1"))]
BOND = PowerBond(force="s2.F", displacement="s1.x")


def oscillator(
    fmus,
    *,
    kind="jacobi",
    hold="zoh",
    iteration="none",
    max_iterations=1,
    acceleration="none",
    tol=1e-13,
    H=0.01,
    step_mode="fixed",
    params=None,
    z0=(1.0, 0.3, -0.5, 0.1),
    bonds=(),
    step_kw=None,
    s1_extra=None,
    order=("s1", "s2"),
    acc_kw=None,
    predictor="constant",
) -> CoSimulation:
    """A CoSimulation of the two-mass oscillator; ``params`` as for analytic.amplification."""
    p = {"m1": 1.0, "m2": 1.0, "c1": 1.0, "c2": 1.0, "ck": 10.0, "d1": 0.02, "d2": 0.02, **(params or {})}
    s1 = {"m": p["m1"], "c": p["c1"], "d": p["d1"], "x0": z0[0], "v0": z0[1], **(s1_extra or {})}
    s2 = {"m": p["m2"], "c": p["c2"], "d": p["d2"], "ck": p["ck"], "dk": 0.0, "x0": z0[2], "v0": z0[3]}
    units = {"s1": Unit("s1", fmus["mass"], s1), "s2": Unit("s2", fmus["coupled"], s2)}
    scheme = SchemeConfig(
        kind=kind,
        order=order,
        hold=hold,
        iteration=iteration,
        max_iterations=max_iterations,
        predictor=predictor,
        convergence=ConvergenceConfig(measure="absolute", abs_tol=tol),
        acceleration=AccelerationConfig(kind=acceleration, **(acc_kw or {})),
        bonds=bonds,
    )
    return CoSimulation(units, CONNECTIONS, scheme, StepConfig(mode=step_mode, H=H, **(step_kw or {})))


def state(sim: CoSimulation) -> np.ndarray:
    """z = (x1, v1, x2, v2) from the units' outputs."""
    o = sim.outputs()
    return np.array([o["s1.x"], o["s1.v"], o["s2.x"], o["s2.v"]], dtype=float)


def trajectory(sim: CoSimulation, t_stop: float, steps: int | None = None) -> np.ndarray:
    """Initialise, then record z after every accepted step: array (n + 1, 4)."""
    sim.initialize(0.0, t_stop)
    zs = [state(sim)]
    while sim.t < t_stop and (steps is None or len(zs) <= steps):
        sim.advance()
        zs.append(state(sim))
    return np.array(zs)


def total_energy(sim: CoSimulation) -> float:
    """Stored + dissipated energy of both units [J]."""
    o = sim.outputs()
    return float(o["s1.energy"] + o["s2.energy"] + o["s1.dissipation"] + o["s2.dissipation"])


def identified_matrix(zs: np.ndarray) -> np.ndarray:
    """Least-squares M̂ with z_{n+1} ≈ M̂ z_n (docs/theory/coupling.md §3)."""
    Z0, Z1 = zs[:-1], zs[1:]
    X, *_ = np.linalg.lstsq(Z0, Z1, rcond=None)
    return X.T
