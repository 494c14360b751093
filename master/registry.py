"""Units a scenario names → FMU files: a path on disk, or a unit this project builds (cached by its build inputs).

A scenario's ``[units.<name>]`` gives either ``fmu = "path"`` (relative to the scenario file) or
``build = "..."``:

- ``oscillator.<name>`` — the test FMUs of :mod:`rebcosim.master.testing` (two-mass oscillator, 1-DOF
  algebraic), built by ``build_test_fmu(name, out_dir, **build_options)``;
- ``peec`` / ``sph`` — the tape's units, built per coupling grid by
  ``rebcosim.fmus.build.build_cached(kind, grid, parameters, cache_dir)``.

The builders are imported only when a scenario needs them, so a missing or unfinished builder is a clear
:class:`RegistryError` for that unit, not an import failure of the master. Built FMUs land in the cache
folder :func:`default_cache_dir` (``$REBCOSIM_FMU_CACHE``, else ``~/.cache/rebcosim/fmus``; the same folder
``rebcosim.fmus.build`` uses by default).
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

from rebcosim.models.common.grid import CouplingGrid
from rebcosim.models.common.materials import TapeGeometry

from .archive import ArchiveError, check_unpacked_size

#: coupling grid of a built peec/sph unit when the scenario names none (docs/design.md §3.1: 10 × 45 for CI)
DEFAULT_GRID = "10x45"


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


def _build_oscillator(name: str, options: dict, cache_dir: Path) -> Path:
    try:
        from rebcosim.master.testing import build_test_fmu
    except ImportError as exc:
        raise RegistryError(f"the test-FMU builder rebcosim.master.testing is not available ({exc})") from None
    try:
        return Path(build_test_fmu(name, cache_dir, **options))
    except (ValueError, TypeError, KeyError) as exc:
        raise RegistryError(f"oscillator.{name}: {exc}") from None


def _build_tape_unit(kind: str, grid_text: str | None, options: dict, cache_dir: Path) -> Path:
    try:
        from rebcosim.fmus.build import build_cached
    except ImportError as exc:
        raise RegistryError(f"the FMU builder rebcosim.fmus.build is not available yet ({exc})") from None
    options = dict(options)
    geometry = TapeGeometry()
    length = float(options.pop("length", geometry.length))
    width = float(options.pop("width", geometry.width))
    try:
        grid = CouplingGrid.parse(grid_text or DEFAULT_GRID, length=length, width=width)
    except ValueError as exc:
        raise RegistryError(str(exc)) from None
    try:
        return Path(build_cached(kind, grid, options, cache_dir=cache_dir))
    except Exception as exc:  # the builder's own errors (bad option, failed build) are this unit's problem
        raise RegistryError(f"{kind} ({grid.label}): {exc}") from None


def oversized_unit(name: str, spec) -> str | None:
    """The problem of built peec/sph unit ``name`` whose model would exceed the memory limit, found from its grid
    and parameters before anything is built (``rebcosim.fmus.slave.memory_limit``), else None.

    The message starts with the key it blames: ``units.<name>.grid = …``, ``units.<name>.parameters.<p> = …``,
    ``units.<name>.build_options.<p> = …``, or ``REBCOSIM_MEMORY_LIMIT = …`` when that variable is not a number
    of bytes. Values this check cannot read are left to the unit's own validation.
    """
    if spec.build not in ("peec", "sph"):
        return None
    try:
        from rebcosim.fmus.build import parse_grid, slave_class
        from rebcosim.fmus.slave import MEMORY_LIMIT_VARIABLE

        cls = slave_class(spec.build)
    except ImportError:
        return None  # resolving the unit reports the missing builder
    from .quantities import to_si

    declared = {p.name: p for p in cls.PARAMETERS}
    nw, nl = parse_grid(spec.grid or DEFAULT_GRID)  # the schema checked its form
    values = {}
    for pname, value in {**spec.build_options, **spec.parameters}.items():
        if pname in declared:
            try:
                si = (
                    to_si(value, declared[pname].unit)
                    if isinstance(value, str) and declared[pname].kind == "real"
                    else value
                )
                values[pname] = declared[pname].coerce(si)
            except (ValueError, KeyError):
                continue
    values = cls.start_values(values)
    try:
        cls.check_memory(nw, nl, values)
    except ValueError as exc:
        text = str(exc).removeprefix("parameter ")
        key = text.partition(" = ")[0]
        if key == MEMORY_LIMIT_VARIABLE:
            return text
        section = "parameters." if key in spec.parameters else "build_options." if key in spec.build_options else ""
        return f"units.{name}.{section}{text}"
    return None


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
    kind, _, sub = spec.build.partition(".")
    if kind == "oscillator":
        return _build_oscillator(sub, spec.build_options, cache_dir)
    return _build_tape_unit(kind, spec.grid, spec.build_options, cache_dir)
