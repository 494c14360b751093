"""rebcosim's own linux64 model binary: the FMI 2.0 wrapper of the Python slave (``fmus/fmi2_python.c``).

pythonfmu 0.7's C++ wrapper (``libpythonfmu-export.so``; version 0.7.0 = commit f301adc of
github.com/NTNU-IHB/PythonFMU, ``pythonfmu-export/src/pythonfmu``) crashes Python hosts:

- ``PySlaveInstance.cpp`` ``findClass`` Py_DECREFs the entry module's ``__dict__`` (a borrowed reference) on
  every ``fmi2Instantiate``;
- after a Python exception ``handle_py_exception`` releases the instance, its class and its log queue, and
  ``fmi2FreeInstance`` / ``fmi2Reset`` release them again;
- its library destructor ``finalizePythonInterpreter`` resets a static ``std::shared_ptr`` that the C++ static
  destructors already freed, corrupting the heap at process exit (valgrind).

The first two free objects that are still in use, and the garbage collector can later crash on them in whatever
code runs then: the likeliest cause of CI's "Fatal Python error: Segmentation fault … Garbage-collecting" in
CI runs, never reproduced locally. pythonfmu also turns every
Python exception into fmi2Fatal (``fmi2.cpp``), so an invalid parameter cannot end initialisation with fmi2Error.

So each FMU's model binary ``binaries/linux64/<modelIdentifier>.so`` is this project's wrapper, compiled at
build time against the Python stable ABI: the same contract towards the slave as pythonfmu, each reference
owned once, no static C++ objects, no interpreter finalisation, and fmi2Error from an initialisation call when
the slave reported a user error first (:func:`..ports.report_user_error`, just before it raises for an invalid
parameter). pythonfmu's binary stays in the FMU beside it as ``libpythonfmu-export.so``, unused by the FMU: it is
the baseline that :func:`without_shim` restores for tests and benchmarks. Other platforms' binaries are
pythonfmu's own (there an invalid parameter ends initialisation with fmi2Fatal), and so is the linux64 binary
of an FMU built without a C compiler; the slave then compensates pythonfmu's reference faults itself
(:class:`..ports.VectorSlave`).

>>> shim_binary_name("RebcosimPeec")
'binaries/linux64/RebcosimPeec.so'
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sysconfig
import tempfile
import zipfile
from pathlib import Path

SOURCE = Path(__file__).with_name("fmi2_python.c")
WRAPPED = "libpythonfmu-export.so"  # pythonfmu's own binary, kept beside ours as the tests' baseline
WRAPPER_VERSION = 2  # rebcosim_status_shim_version() of fmi2_python.c (1 was a shim forwarding to pythonfmu)


class ShimBuildError(RuntimeError):
    """The FMI wrapper could not be compiled (no C compiler or Python headers, or it failed); the message says
    why."""


def shim_binary_name(model_identifier: str) -> str:
    """Path of the linux64 model binary inside an FMU."""
    return f"binaries/linux64/{model_identifier}.so"


def compile_shim(out_dir: str | Path, compiler: str | None = None) -> Path:
    """Compile ``fmi2_python.c`` into ``out_dir/fmi2_python.so``; :class:`ShimBuildError` if it can't.

    The Python symbols stay undefined: the host process provides them (a Python host, or libpython loaded
    globally).
    """
    cc = compiler or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise ShimBuildError("no C compiler (cc or gcc) on PATH: the linux64 FMI wrapper cannot be built")
    include = sysconfig.get_paths()["include"]
    if not (Path(include) / "Python.h").is_file():
        raise ShimBuildError(f"no Python.h in {include}: the linux64 FMI wrapper cannot be built")
    target = Path(out_dir) / "fmi2_python.so"
    cmd = [cc, "-shared", "-fPIC", "-O2", "-Wall", "-fvisibility=hidden", f"-I{include}", "-o", str(target)]
    cmd.append(str(SOURCE))
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise ShimBuildError(f"{' '.join(cmd)} failed:\n{proc.stderr.strip()}")
    return target


def install_shim(fmu_path: str | Path, model_identifier: str) -> None:
    """Make the FMI wrapper the linux64 model binary of the ``.fmu`` at ``fmu_path`` (in place); pythonfmu's
    binary moves beside it as ``libpythonfmu-export.so``."""
    fmu_path = Path(fmu_path)
    binary = shim_binary_name(model_identifier)
    wrapped = f"binaries/linux64/{WRAPPED}"
    with tempfile.TemporaryDirectory(dir=fmu_path.parent) as tmp:
        shim = compile_shim(tmp).read_bytes()
        rewritten = Path(tmp) / fmu_path.name
        with zipfile.ZipFile(fmu_path) as src, zipfile.ZipFile(rewritten, "w", zipfile.ZIP_DEFLATED) as dst:
            names = src.namelist()
            if binary not in names:
                raise ShimBuildError(f"{fmu_path.name} has no {binary} to wrap")
            if wrapped in names:
                raise ShimBuildError(f"{fmu_path.name} already holds {wrapped}: the wrapper is installed")
            for item in src.infolist():
                data = src.read(item.filename)
                if item.filename == binary:
                    moved = zipfile.ZipInfo(wrapped, date_time=item.date_time)
                    moved.external_attr, moved.compress_type = item.external_attr, zipfile.ZIP_DEFLATED
                    dst.writestr(moved, data)
                    dst.writestr(item, shim)
                else:
                    dst.writestr(item, data)
        shutil.move(str(rewritten), fmu_path)


def without_shim(fmu_path: str | Path, target: str | Path, model_identifier: str) -> Path:
    """Write to ``target`` a copy of the ``.fmu`` whose linux64 model binary is pythonfmu's wrapper again, as
    pythonfmu builds it (the baseline of tests and benchmarks); returns ``target``."""
    binary, wrapped = shim_binary_name(model_identifier), f"binaries/linux64/{WRAPPED}"
    with zipfile.ZipFile(fmu_path) as src, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as dst:
        if wrapped not in src.namelist():
            raise ShimBuildError(f"{Path(fmu_path).name} has no rebcosim wrapper ({wrapped} is missing)")
        for item in src.infolist():
            if item.filename == binary:
                continue
            data = src.read(item.filename)
            if item.filename == wrapped:
                item.filename = binary
            dst.writestr(item, data)
    return Path(target)


def install_shim_if_possible(fmu_path: str | Path, model_identifier: str) -> bool:
    """:func:`install_shim` on linux64 where a C compiler and Python's headers are at hand; False (the FMU keeps
    pythonfmu's binary) elsewhere. For the test units, which run either way."""
    import sys

    if sys.platform != "linux":
        return False
    try:
        install_shim(fmu_path, model_identifier)
    except ShimBuildError:
        return False
    return True


class Linux64Binary:
    """This wrapper as the linux64 model binary of pythonfmu FMUs that others build (the master's linear units):
    registered under the entry-point group ``rebcosim.fmu_binaries`` as ``linux64`` (pyproject.toml)."""

    @property
    def version(self) -> str:
        """SHA-256 of ``fmi2_python.c``: part of the cache key of an FMU that carries the wrapper."""
        return hashlib.sha256(SOURCE.read_bytes()).hexdigest()

    def install_if_possible(self, fmu_path: str | Path, model_identifier: str) -> bool:
        """:func:`install_shim_if_possible`."""
        return install_shim_if_possible(fmu_path, model_identifier)


LINUX64 = Linux64Binary()
