"""The tape's unit kinds ``peec`` and ``sph`` as the master sees them: registered under the entry-point group
``rebcosim.unit_kinds`` (pyproject.toml), so the master builds them without knowing what they are.

A scenario's ``[units.<name>] build = "peec"`` (or ``"sph"``) with an optional ``grid = "NWxNL"`` reaches
:meth:`TapeUnitKind.build`, which builds the FMU for that coupling grid through :func:`.build.build_cached`
(cached by its build inputs). The master's side of the protocol: :mod:`rebcosim.master.registry`.

>>> PEEC.default_grid, PEEC.check_grid("10x45")
('10x45', None)
"""

from __future__ import annotations

from pathlib import Path

from ..models.common.grid import CouplingGrid, parse_grid
from ..models.common.materials import TapeGeometry

#: coupling grid of a built peec/sph unit when the scenario names none (docs/design.md §3.1: 10 × 45 for CI)
DEFAULT_GRID = "10x45"


class TapeUnitKind:
    """One of the tape's units, built per coupling grid.

    name : str — the kind as a scenario writes it (``build = name``)
    """

    takes_variant = False  #: ``build = "<name>"`` alone, never ``"<name>.<variant>"``
    takes_grid = True  #: the scenario's ``grid`` applies (structural: one FMU per grid)
    default_grid = DEFAULT_GRID

    def __init__(self, name: str):
        self.name = name
        self.spelling = f"`{name}`"  #: how a scenario writes it, in messages

    def check_grid(self, text: str) -> None:
        """``ValueError`` saying how to write a grid when ``text`` is not ``"NWxNL"``."""
        try:
            parse_grid(text)
        except ValueError:
            raise ValueError("expected `NWxNL`, e.g. `10x45`") from None

    def build(self, variant: str, grid: str | None, options: dict, cache_dir: Path) -> Path:
        """The FMU of this kind for ``grid`` (default :data:`DEFAULT_GRID`) and build options ``options``
        (``length`` and ``width`` [m] also size the grid). ImportError when the builder is not installed;
        ValueError for a bad grid; the builder's own errors otherwise."""
        from .build import build_cached

        options = dict(options)
        geometry = TapeGeometry()
        length = float(options.pop("length", geometry.length))
        width = float(options.pop("width", geometry.width))
        cells = CouplingGrid.parse(grid or DEFAULT_GRID, length=length, width=width)
        try:
            return Path(build_cached(self.name, cells, options, cache_dir=cache_dir))
        except Exception as exc:  # a bad option or a failed build: said with the grid it was for
            raise RuntimeError(f"{self.name} ({cells.label}): {exc}") from None

    def memory_problem(self, grid: str | None, settings: dict, to_si) -> tuple[str, str, bool] | None:
        """(key, message, environment) when the model of ``grid`` and ``settings`` (build options and
        parameters by name, as the scenario wrote them) would exceed the memory limit
        (:func:`.slave.memory_limit`), found before anything is built; else None.

        ``to_si(value, si_unit)`` converts a quantity the scenario wrote with a unit. The message starts with
        the key it blames (``grid = …``, ``<parameter> = …``); ``environment`` is True when the key is the
        environment variable ``REBCOSIM_MEMORY_LIMIT`` rather than a setting of the unit. Values this check
        cannot read are left to the unit's own validation; None too when the builder is not installed.
        """
        try:
            from .build import slave_class
            from .slave import MEMORY_LIMIT_VARIABLE

            cls = slave_class(self.name)
        except ImportError:
            return None
        declared = {p.name: p for p in cls.PARAMETERS}
        nw, nl = parse_grid(grid or DEFAULT_GRID)  # the schema checked its form
        values = {}
        for pname, value in settings.items():
            if pname in declared:
                try:
                    spec = declared[pname]
                    si = to_si(value, spec.unit) if isinstance(value, str) and spec.kind == "real" else value
                    values[pname] = spec.coerce(si)
                except (ValueError, KeyError):
                    continue
        try:
            cls.check_memory(nw, nl, cls.start_values(values))
        except ValueError as exc:
            text = str(exc).removeprefix("parameter ")
            key = text.partition(" = ")[0]
            return key, text, key == MEMORY_LIMIT_VARIABLE
        return None


PEEC = TapeUnitKind("peec")
SPH = TapeUnitKind("sph")
