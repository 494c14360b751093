"""Units a scenario names → FMU files: a path on disk, or a unit of a registered kind (cached by its build inputs).

A scenario's ``[units.<name>]`` gives either ``fmu = "path"`` (relative to the scenario file) or
``build = "<kind>"`` / ``"<kind>.<variant>"``. The kinds are registered under the entry-point group
:data:`UNIT_KINDS` (``[project.entry-points."rebcosim.unit_kinds"]`` in pyproject.toml), so the master builds
them without importing what builds them; rebcosim registers

- ``oscillator.<name>`` — the linear units of :mod:`rebcosim.master.oscillator_units` (two-mass oscillator,
  1-DOF algebraic force);
- ``peec`` / ``sph`` — the tape's units, built per coupling grid (``rebcosim.fmus.kinds``).

A kind is an object with

- ``name``, ``spelling`` (how a scenario writes it, for messages: ``"`peec`"``, ``"`oscillator.<name>`"``),
  ``takes_variant`` (``build = "<kind>.<variant>"``), ``takes_grid`` (the scenario's ``grid`` applies) and
  ``default_grid``;
- ``check_grid(text)`` — ``ValueError`` saying how a grid is written (kinds that take one);
- ``build(variant, grid, options, cache_dir) -> Path`` — the FMU file, built or from the cache;
- ``memory_problem(grid, settings, to_si)`` (optional) — ``(key, message, environment)`` when the unit's model
  would exceed the memory limit, found before anything is built, else None.

A kind whose builder is missing is a clear :class:`RegistryError` for that unit, not an import failure of the
master. Built FMUs land in the cache folder :func:`default_cache_dir` (``$REBCOSIM_FMU_CACHE``, else
``~/.cache/rebcosim/fmus``; the folder the tape's builder uses by default too).
"""

from __future__ import annotations

import functools
import os
import re
import zipfile
from importlib.metadata import entry_points
from pathlib import Path

from .archive import ArchiveError, check_unpacked_size

#: entry-point group of the unit kinds a scenario can build
UNIT_KINDS = "rebcosim.unit_kinds"
_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class RegistryError(Exception):
    """A unit could not be turned into an FMU file; the message says why and what was expected."""


def default_cache_dir() -> Path:
    """Where built FMUs are cached: ``$REBCOSIM_FMU_CACHE`` or ``~/.cache/rebcosim/fmus``."""
    env = os.environ.get("REBCOSIM_FMU_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "rebcosim" / "fmus"


def fmu_file(path: str | Path, base_dir: Path) -> Path:
    """An FMU path from a scenario, resolved against the scenario's folder and checked to be an FMU archive."""
    if "\0" in str(path):  # os calls reject it with a bare ValueError ("embedded null byte")
        raise RegistryError(f"FMU path {str(path)!r} contains a null character")
    path = Path(path).expanduser()
    if not path.is_absolute():
        path = base_dir / path
    try:
        path = path.resolve()
        found = path.is_file()
    except (OSError, ValueError) as exc:  # e.g. a name too long for the file system
        raise RegistryError(f"FMU path {str(path)!r} cannot be opened: {exc}") from None
    if not found:
        raise RegistryError(f"no FMU file at {path}")
    if not zipfile.is_zipfile(path):
        raise RegistryError(f"{path} is not an FMU (an FMU is a zip archive with modelDescription.xml)")
    try:
        check_unpacked_size(path)
    except ArchiveError as exc:
        raise RegistryError(str(exc)) from None
    return path


@functools.cache
def unit_kinds() -> dict:
    """The registered unit kinds by name (entry-point group :data:`UNIT_KINDS`), sorted by name; a kind whose
    module cannot be imported stands there as a placeholder that the schema accepts and :func:`resolve_unit`
    refuses, saying the builder is missing."""
    kinds = {}
    for point in sorted(entry_points(group=UNIT_KINDS), key=lambda p: p.name):
        try:
            kinds[point.name] = point.load()
        except ImportError:
            kinds[point.name] = _Missing(point.name, point.value)
    return kinds


class _Missing:
    """A registered kind whose module does not import: accepted by the schema, refused when it is built."""

    takes_variant = takes_grid = None  # either spelling; the builder's absence is the problem reported
    default_grid = None

    def __init__(self, name: str, value: str):
        self.name, self.value = name, value
        self.spelling = f"`{name}`"

    def check_grid(self, text: str) -> None:
        return None

    def build(self, variant, grid, options, cache_dir):
        raise ImportError(f"{self.value} cannot be imported")


def kind_problem(build: str, grid: str | None) -> str | None:
    """What is wrong with ``build = …`` (and ``grid = …``) of a unit entry, for the schema; None when valid."""
    kinds = unit_kinds()
    name, _, variant = build.partition(".")
    kind = kinds.get(name)
    bad_variant = bool(variant) and not _IDENTIFIER.match(variant)
    if kind is None or bad_variant or (kind.takes_variant is not None and bool(variant) != kind.takes_variant):
        spellings = [k.spelling for k in kinds.values()]
        expected = ", ".join(spellings[:-1]) + f" or {spellings[-1]}" if len(spellings) > 1 else "".join(spellings)
        return f"build = {build!r}: expected {expected or 'a registered unit kind (none is installed)'}"
    if grid is not None:
        if kind.takes_grid is False:
            takes = [k.spelling for k in kinds.values() if k.takes_grid]
            return f"grid = {grid!r} applies only to built {'/'.join(t.strip('`') for t in takes)} units"
        try:
            kind.check_grid(grid)
        except ValueError as exc:
            return f"grid = {grid!r}: {exc}"
    return None


def oversized_unit(name: str, spec) -> str | None:
    """The problem of built unit ``name`` whose model would exceed the memory limit, found from its grid and
    parameters before anything is built (the kind's ``memory_problem``), else None.

    The message starts with the key it blames: ``units.<name>.grid = …``, ``units.<name>.parameters.<p> = …``,
    ``units.<name>.build_options.<p> = …``, or the environment variable's name (``REBCOSIM_MEMORY_LIMIT = …``)
    when that is what is wrong. Values this check cannot read are left to the unit's own validation.
    """
    if spec.build is None:
        return None
    kind = unit_kinds().get(spec.build.partition(".")[0])
    check = getattr(kind, "memory_problem", None)
    if check is None:
        return None
    from .quantities import to_si

    found = check(spec.grid, {**spec.build_options, **spec.parameters}, to_si)
    if found is None:
        return None
    key, text, environment = found
    if environment:
        return text
    section = "parameters." if key in spec.parameters else "build_options." if key in spec.build_options else ""
    return f"units.{name}.{section}{text}"


def resolve_unit(spec, base_dir: Path, cache_dir: Path | None = None) -> Path:
    """The FMU file of one ``[units.<name>]`` entry (a :class:`rebcosim.master.scenario.UnitSpec`).

    Parameters
    ----------
    spec : UnitSpec — validated unit entry (exactly one of ``fmu`` / ``build``)
    base_dir : Path — the scenario file's folder, anchor of relative ``fmu`` paths
    cache_dir : Path | None — where built units are cached; default :func:`default_cache_dir`

    Raises :class:`RegistryError` naming what is missing.
    """
    if spec.fmu is not None:
        return fmu_file(spec.fmu, base_dir)
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache_dir.mkdir(parents=True, exist_ok=True)
    name, _, variant = spec.build.partition(".")
    kind = unit_kinds().get(name)
    if kind is None:
        raise RegistryError(f"no unit kind {name!r} is registered (entry-point group {UNIT_KINDS})")
    try:
        return Path(kind.build(variant, spec.grid, spec.build_options, cache_dir))
    except ImportError as exc:
        raise RegistryError(f"the builder of {kind.spelling} units is not available ({exc})") from None
    except Exception as exc:  # the builder's own errors (bad option, failed build) are this unit's problem
        raise RegistryError(str(exc)) from None
