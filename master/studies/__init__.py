"""Coupling-scheme studies: sweeps of a scenario over any of its keys, run as tasks on dask.distributed.

``rebcosim study SCENARIO --vary key=v1,v2,... [--vary ...] --reference KEY=VALUE... --out DIR`` runs the
scenario once per point of the Cartesian product of the ``--vary`` axes (each point is a list of ``--set``
overrides, :func:`rebcosim.master.scenario.apply_overrides`), plus one *reference* run (the scenario with the
``--reference`` overrides, e.g. a fine macro-step), and writes one table with a row per run
(docs/theory/coupling.md §3):

- ``error``: max over the run's communication points and the compared outputs of |y − y_ref| / max|y_ref|
  (per output; the reference is interpolated linearly in time — choose its step to divide every step swept);
- ``max_residual``: max over the steps of the coupling defect ‖y(tₙ₊₁) − u‖∞, u the input values the units
  stepped with (the held old value without iteration, the last iterate with it);
- ``error_abs``: the same maximum of |y − y_ref| without the scaling, in the outputs' own units;
- ``iterations_mean`` / ``iterations_max``: unit evaluations per macro-step; ``rejected``: attempts of a step
  that failed and were tried again (with the acceleration's history dropped, or a cut step), summed over the run;
- ``rho`` / ``det``: spectral radius and determinant of the identified one-step map zₙ₊₁ ≈ M̂ zₙ (exact DMD on a
  delay embedding, :func:`identify_amplification`); ``contraction``: median ratio of successive iteration
  residuals (ρ of the fixed-point iteration, docs/theory/coupling.md §2.5);
- ``verdict``: ``stable``; ``unstable`` (ρ̂ > 1 + ``rho_tol``, a NaN, a state or the coupling defect beyond
  ``divergence_factor`` × its scale, or the step cut below H_min — fmi2Discard or no convergence — with
  ``fail_step`` / ``fail_time`` where it happened); ``invalid`` (the scenario point does not validate);
  ``failed`` (any other error, after ``retries`` attempts on the cluster);
- ``rho_analytic`` and the analytic boundary, where the scenario's units have an analytic amplification matrix
  (:func:`analytic_model`, given by the units: the master's test units, two-mass oscillator and 1-DOF algebraic
  force, docs/theory/coupling.md §1–2);
- ``energy_residual``: Σ of the per-port energy residuals over the run [J] (with power bonds); ``wall`` [s].

``--cases FILE`` adds a list of named cases (a TOML file, :func:`load_cases`): each is a set of overrides that
makes one physical case, and every case is run at every point of the ``--vary`` axes. A case that asks for it
gets a reference of its own (its overrides, then the ``--reference`` ones); the others have no error column.

When ``experiment.step`` is one of the axes the other axes' values name a *scheme* (``group``), and the
study also writes the stability boundary per scheme (``boundaries.csv``: the last stable and first unstable
H, refined by ``refine`` bisection runs, and H* where ρ̂(H) − 1 changes sign, interpolated linearly), the
observed convergence order per scheme (``orders.csv``: slope of log error vs log H over the stable runs) and
the plots of :mod:`rebcosim.master.study_plots`.

Runs are tasks on a :class:`distributed.LocalCluster` (``workers`` processes with one thread each: two
pythonfmu units never run concurrently in one process) or on the cluster at ``scheduler``; ``workers = 0``
runs them serially in this process. The table is rewritten as runs finish, so a study that is stopped
keeps what it has.

References: [Tu2014] Tu, Rowley, Luchtenburg, Brunton & Kutz, "On dynamic mode decomposition", J. Comput.
Dyn. 1 (2014) 391 (exact DMD); [Kubler2000] Kübler & Schiehlen, Math. Comput. Model. Dyn. Syst. 6 (2000) 93
(the two-mass oscillator); [Arnold2013] Arnold, Clauß & Schierz, Arch. Mech. Eng. 60 (2013) 75 (orders).

The package, in reading order: :mod:`.spec` (axes, cases, runs, :class:`Study`), :mod:`.run` (one run with its
divergence monitor, the sweep), :mod:`.identification` (the measures of a run and the analytic references),
:mod:`.executor` (serial or dask.distributed), :mod:`.tables` (the tables and their summaries), :mod:`.cli`
(``rebcosim study``).
"""

from .cli import add_arguments, main, study_from_args
from .executor import Executor
from .identification import (
    analytic_boundary,
    analytic_model,
    contraction_rate,
    identify_amplification,
    spectral_estimates,
    trajectory_error,
)
from .run import Diverged, DivergenceMonitor, execute_run, run_study
from .spec import CASE_KEY, STEP_KEY, Axis, Case, RunSpec, Study, StudyError, expand, load_cases, parse_vary
from .tables import COLUMNS, VERDICTS, StudyResult, boundaries, convergence_orders, load_result, read_table

__all__ = [
    "CASE_KEY",
    "COLUMNS",
    "STEP_KEY",
    "VERDICTS",
    "Axis",
    "Case",
    "Diverged",
    "DivergenceMonitor",
    "Executor",
    "RunSpec",
    "Study",
    "StudyError",
    "StudyResult",
    "add_arguments",
    "analytic_boundary",
    "analytic_model",
    "boundaries",
    "contraction_rate",
    "convergence_orders",
    "execute_run",
    "expand",
    "identify_amplification",
    "load_cases",
    "load_result",
    "main",
    "parse_vary",
    "read_table",
    "run_study",
    "spectral_estimates",
    "study_from_args",
    "trajectory_error",
]
