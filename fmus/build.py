"""Build the PEEC and SPH FMUs per coupling grid, cached by their build parameters (docs/design.md §3.1, §6).

An FMU holds, in ``resources/``:

- ``<kind>_fmu_<tag>.py`` — a generated entry script (pythonfmu's "slave module"); its name is unique per
  build, so FMUs of two grids, the two kinds, and two instances of one FMU all load in one process;
- ``rebcosim_<kind>_<codehash>/`` — the model code (``models/common``, ``models/<kind>``) and the slave
  (``fmus/ports.py``, ``fmus/slave.py``, ``fmus/<kind>_fmu.py``) under a package name unique to this code version;
- ``requirements.txt`` — what the host's Python needs (numpy, scipy, numba), for ``pythonfmu deploy``.

On Linux the model binary ``binaries/linux64/<id>.so`` is rebcosim's own FMI wrapper of the Python slave
(:mod:`.shim`, ``fmus/fmi2_python.c``): pythonfmu 0.7's binary has reference-counting faults that crash Python
hosts, and cannot return fmi2Error for an invalid parameter.

On its first import the entry script copies the bundled package to a stable per-version folder
(``$REBCOSIM_FMU_CODE_DIR``, default ``~/.cache/rebcosim/fmu-code``) and imports it from there. numba keys its
on-disk cache on the source file's path, and every host extracts an FMU to a new temporary folder, so without
this each instantiation would recompile; with it a new extraction finds a warm cache (``NUMBA_CACHE_DIR``,
default ``~/.cache/rebcosim/numba`` when the host has not set one).

    >>> parse_grid("10x45")
    (10, 45)
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import os
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

from fmpy.validation import validate_fmu

from ..models.common.grid import parse_grid as parse_spelling
from .modelstructure import rewrite_fmu
from .shim import SOURCE as SHIM_SOURCE
from .shim import ShimBuildError, install_shim

PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # the folder that installs as `rebcosim`
STUB_VERSION = 2  # bump when the entry-script template changes (part of the cache key)

KINDS = {
    "peec": {"slave_module": "peec_fmu", "slave_class": "PeecFmu", "model_identifier": "RebcosimPeec"},
    "sph": {"slave_module": "sph_fmu", "slave_class": "SphFmu", "model_identifier": "RebcosimSph"},
}


class FmuBuildError(RuntimeError):
    """The FMU could not be built or did not validate; the message says why."""


def parse_grid(grid) -> tuple[int, int]:
    """(nw, nl) from ``"NWxNL"`` (:func:`rebcosim.models.common.grid.parse_grid`), a ``(nw, nl)`` pair or a
    ``CouplingGrid``."""
    if hasattr(grid, "nw") and hasattr(grid, "nl"):
        nw, nl = grid.nw, grid.nl
    elif isinstance(grid, str):
        return parse_spelling(grid)
    else:
        try:
            nw, nl = (int(v) for v in grid)
        except (TypeError, ValueError):
            raise ValueError(f"grid must be 'NWxNL', (nw, nl) or a CouplingGrid, got {grid!r}") from None
    if nw < 1 or nl < 1:
        raise ValueError(f"grid {nw}x{nl}: both cell counts must be ≥ 1")
    return int(nw), int(nl)


def _check_kind(kind: str) -> dict:
    if kind not in KINDS:
        raise ValueError(f"FMU kind {kind!r}: must be one of {', '.join(KINDS)}")
    return KINDS[kind]


def bundled_files(kind: str) -> dict[str, Path]:
    """Relative path inside the bundle package → source file, for the FMU of ``kind``."""
    spec = _check_kind(kind)
    files: dict[str, Path] = {"__init__.py": PACKAGE_ROOT / "__init__.py"}
    files["models/__init__.py"] = PACKAGE_ROOT / "models" / "__init__.py"
    for sub in ("common", kind):
        for path in sorted((PACKAGE_ROOT / "models" / sub).rglob("*.py")):
            files[path.relative_to(PACKAGE_ROOT).as_posix()] = path
    files["fmus/__init__.py"] = PACKAGE_ROOT / "fmus" / "__init__.py"
    files["fmus/ports.py"] = PACKAGE_ROOT / "fmus" / "ports.py"
    files["fmus/slave.py"] = PACKAGE_ROOT / "fmus" / "slave.py"
    files[f"fmus/{spec['slave_module']}.py"] = PACKAGE_ROOT / "fmus" / f"{spec['slave_module']}.py"
    return files


def code_hash(kind: str) -> str:
    """SHA-256 over the bundled sources and the pythonfmu version: the code version of an FMU."""
    import pythonfmu

    digest = hashlib.sha256(f"pythonfmu {pythonfmu.__version__}; stub {STUB_VERSION}".encode())
    for rel, path in bundled_files(kind).items():
        digest.update(rel.encode() + b"\0" + path.read_bytes() + b"\0")
    digest.update(b"fmi2 wrapper\0" + SHIM_SOURCE.read_bytes())
    return digest.hexdigest()


def slave_class(kind: str):
    """The slave class of ``kind`` from the installed package (used to check parameters and list ports)."""
    spec = _check_kind(kind)
    module = importlib.import_module(f"rebcosim.fmus.{spec['slave_module']}")
    return getattr(module, spec["slave_class"])


def normalise_parameters(kind: str, parameters: dict | None, grid=None) -> dict:
    """Parameters coerced to their FMI types, without those equal to their defaults (so equal FMUs share a
    cache key); ``ValueError`` naming an unknown or ill-typed one. A ``CouplingGrid`` given as ``grid``
    contributes its ``length`` and ``width`` [m] unless ``parameters`` set them."""
    cls = slave_class(kind)
    specs = {p.name: p for p in cls.PARAMETERS}
    given = dict(parameters or {})
    for name in ("length", "width"):
        if hasattr(grid, name):
            given.setdefault(name, getattr(grid, name))
    out = {}
    for name, value in sorted(given.items()):
        if name not in specs:
            raise ValueError(f"{kind} FMU has no parameter {name!r}; parameters: {', '.join(sorted(specs))}")
        value = specs[name].coerce(value)
        if value != specs[name].coerce(specs[name].default):
            out[name] = value
    return out


def build_key(kind: str, grid, parameters: dict | None = None) -> str:
    """Cache key of an FMU: kind, grid, parameters and code version."""
    nw, nl = parse_grid(grid)
    params = normalise_parameters(kind, parameters)
    text = json.dumps([kind, nw, nl, params, code_hash(kind)], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


_STUB = '''"""rebcosim {kind} FMU, grid {nw}x{nl}.

Generated by rebcosim.fmus.build: edit fmus/{slave_module}.py instead.
"""
import os as _os
import shutil as _shutil
import sys as _sys
import tempfile as _tempfile
from pathlib import Path as _Path

BUNDLE = "{bundle}"


def _stable_code_root():
    """Copy the bundled package to a stable per-version folder once; return the folder to import it from."""
    here = _Path(__file__).resolve().parent
    root = _Path(_os.environ.get("REBCOSIM_FMU_CODE_DIR") or _Path.home() / ".cache" / "rebcosim" / "fmu-code")
    try:
        root.mkdir(parents=True, exist_ok=True)
        if not (root / BUNDLE / "__init__.py").exists():
            tmp = _Path(_tempfile.mkdtemp(prefix=BUNDLE + ".", dir=root))
            _shutil.copytree(here / BUNDLE, tmp / BUNDLE)  # copy2 keeps mtimes: numba's cache stamps stay valid
            try:
                _os.rename(tmp / BUNDLE, root / BUNDLE)
            except OSError:  # another process installed it first
                pass
            _shutil.rmtree(tmp, ignore_errors=True)
        _os.environ.setdefault("NUMBA_CACHE_DIR", str(root.parent / "numba"))
        return str(root)
    except OSError:  # read-only home: run from the extraction folder (numba then recompiles per extraction)
        return str(here)


_ROOT = _stable_code_root()
# first on the path even when another FMU put it there already: pythonfmu inserts this FMU's resources folder
# at the front on each instantiation, and a bundle imported from there recompiles on every extraction
if _ROOT in _sys.path:
    _sys.path.remove(_ROOT)
_sys.path.insert(0, _ROOT)

from {bundle}.fmus.{slave_module} import {slave_class} as _Slave  # noqa: E402


class {model_identifier}(_Slave):
    """{kind} unit on the {nw}x{nl} coupling grid."""

    GRID_SHAPE = ({nw}, {nl})
    BUILD_PARAMETERS = {parameters!r}
'''


def build_fmu(kind: str, grid, parameters: dict | None = None, out_dir: str | Path = ".", filename: str | None = None):
    """Build the ``kind`` FMU for ``grid`` with parameter start values ``parameters``; return its path.

    kind : str — "peec" or "sph"
    grid : str | tuple | CouplingGrid — coupling grid, e.g. "10x45"
    parameters : dict — FMU parameter name → start value (SI; see the FMU's parameter list)
    out_dir : path — folder for the .fmu
    filename : str — file name (default ``<kind>_<NWxNL>.fmu``)

    The FMU is validated with ``fmpy.validation.validate_fmu`` after the ModelStructure rewrite;
    :class:`FmuBuildError` lists the problems if it fails.
    """
    from pythonfmu import FmuBuilder

    spec = _check_kind(kind)
    nw, nl = parse_grid(grid)
    params = normalise_parameters(kind, parameters, grid)
    cls = slave_class(kind)
    cls.check_build(nw, nl, params)  # ValueError naming the parameter, before anything is written
    chash = code_hash(kind)
    bundle = f"rebcosim_{kind}_{chash[:12]}"
    tag = build_key(kind, (nw, nl), params)
    module = f"{spec['slave_module']}_{tag[:10]}"
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / (filename or f"{kind}_{nw}x{nl}.fmu")

    with tempfile.TemporaryDirectory(prefix="rebcosim_fmu_") as tmp:
        tmp = Path(tmp)
        for rel, src in bundled_files(kind).items():
            dst = tmp / bundle / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_bytes(src.read_bytes())
            os.utime(dst, ns=(src.stat().st_atime_ns, src.stat().st_mtime_ns))
        stub = tmp / f"{module}.py"
        stub.write_text(
            _STUB.format(kind=kind, nw=nw, nl=nl, bundle=bundle, parameters=params, **spec), encoding="utf-8"
        )
        requirements = tmp / "requirements.txt"
        requirements.write_text(_requirements(), encoding="utf-8")
        built = tmp / "out" / f"{spec['model_identifier']}.fmu"
        saved_path = list(sys.path)
        try:
            FmuBuilder.build_FMU(
                stub,
                dest=built,
                project_files=[tmp / bundle, requirements],
                canGetAndSetFMUstate=True,
                canSerializeFMUstate=True,
            )
        finally:  # the builder imports the script and leaves its folder on sys.path
            sys.path[:] = saved_path
            sys.modules.pop(module, None)
        instance = cls(instance_name="build", resources=None, grid_shape=(nw, nl), build_parameters=params)
        rewrite_fmu(built, instance.output_dependencies_by_name())
        if sys.platform == "linux":
            try:
                install_shim(built, spec["model_identifier"])
            except ShimBuildError as exc:
                warnings.warn(
                    f"{exc}; the FMU keeps pythonfmu's binary (invalid parameters end initialisation with fmi2Fatal)",
                    stacklevel=2,
                )
        problems = validate_fmu(str(built))
        if problems:
            raise FmuBuildError(f"{kind} FMU {nw}x{nl} failed fmpy validation:\n" + "\n".join(problems))
        tmp_target = target.with_name(f".{target.name}.{os.getpid()}.tmp")
        tmp_target.write_bytes(built.read_bytes())
        os.replace(tmp_target, target)
    return target


def _requirements() -> str:
    import numba
    import numpy
    import scipy

    return f"numpy>={numpy.__version__}\nscipy>={scipy.__version__}\nnumba>={numba.__version__}\n"


def default_cache_dir() -> Path:
    """``$REBCOSIM_FMU_CACHE``, else ``~/.cache/rebcosim/fmus``."""
    env = os.environ.get("REBCOSIM_FMU_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "rebcosim" / "fmus"


def build_cached(kind: str, grid, parameters: dict | None = None, cache_dir: str | Path | None = None) -> Path:
    """Path of the ``kind`` FMU for ``grid`` and ``parameters``, building it if the cache lacks it.

    kind : str — "peec" or "sph"
    grid : str | tuple | CouplingGrid — e.g. "10x45" (a CouplingGrid also gives the length and width [m])
    parameters : dict — parameter start values baked into the FMU (part of the cache key)
    cache_dir : path — cache folder (default :func:`default_cache_dir`)

    The build runs in a child process, so the caller's ``sys.modules`` never holds the builder's import of
    the entry script. The key covers the code version, so editing the model code rebuilds.
    """
    nw, nl = parse_grid(grid)
    params = normalise_parameters(kind, parameters, grid)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    key = build_key(kind, (nw, nl), params)
    target = cache / f"{kind}_{nw}x{nl}_{key}.fmu"
    if target.exists():
        return target
    cache.mkdir(parents=True, exist_ok=True)
    request = json.dumps({"kind": kind, "grid": [nw, nl], "parameters": params, "out": str(target)})
    proc = subprocess.run(
        [sys.executable, "-m", "rebcosim.fmus.build", request], capture_output=True, text=True, check=False
    )
    if proc.returncode != 0 or not target.exists():
        raise FmuBuildError(f"building the {kind} FMU {nw}x{nl} failed:\n{proc.stderr.strip()[-4000:]}")
    for line in proc.stderr.splitlines():  # the child's warnings (e.g. no C compiler for the FMI wrapper)
        if "Warning:" in line:
            warnings.warn(f"building the {kind} FMU {nw}x{nl}: {line.strip()}", stacklevel=2)
    return target


def _main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="internal: build one FMU from a JSON request (build_cached)")
    parser.add_argument("request")
    args = parser.parse_args(argv)
    req = json.loads(args.request)
    out = Path(req["out"])
    build_fmu(req["kind"], tuple(req["grid"]), req["parameters"], out_dir=out.parent, filename=out.name)
    return 0


if __name__ == "__main__":
    sys.exit(_main())
