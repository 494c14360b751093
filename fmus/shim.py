"""The status shim: fmi2Error, not fmi2Fatal, for an invalid parameter (linux64; ``fmus/status_shim.c``).

pythonfmu 0.7 cannot return fmi2Error from Python. Its wrapper (``pythonfmu/pythonfmu-export/src/pythonfmu``,
version 0.7.0 = commit f301adc of github.com/NTNU-IHB/PythonFMU):

- ``PySlaveInstance.cpp`` ``handle_py_exception`` (lines 628–660) turns every Python exception into
  ``pythonfmu::fatal_error``;
- ``fmi2.cpp`` catches ``fatal_error`` first and returns fmi2Fatal (e.g. ``fmi2ExitInitializationMode``,
  lines 191–204); its fmi2Error branch catches other C++ exceptions, which no Python call raises;
- ``PySlaveInstance.cpp`` ``SetupExperiment`` / ``EnterInitializationMode`` / ``ExitInitializationMode``
  (lines 227–268) drop the Python method's return value, so returning a status from Python has no effect;
  only ``do_step``'s boolean is read (False → fmi2Discard, ``fmi2.cpp`` lines 545–573).

So each FMU's model binary ``binaries/linux64/<modelIdentifier>.so`` is this project's shim, compiled at build
time, and pythonfmu's wrapper sits beside it as ``libpythonfmu-export.so``. The shim forwards every FMI call;
in the three initialisation calls it returns fmi2Error instead of fmi2Fatal when the slave reported a user
error first (:func:`..ports.report_user_error`, which the slave calls just before it raises for an invalid
parameter).
Every other status, and every other platform's binary (pythonfmu's own), is unchanged: there an invalid
parameter still ends initialisation with fmi2Fatal and the same logged message.

>>> shim_binary_name("RebcosimPeec")
'binaries/linux64/RebcosimPeec.so'
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

SOURCE = Path(__file__).with_name("status_shim.c")
WRAPPED = "libpythonfmu-export.so"  # the name status_shim.c loads pythonfmu's wrapper by


class ShimBuildError(RuntimeError):
    """The status shim could not be compiled (no C compiler, or it failed); the message says why."""


def shim_binary_name(model_identifier: str) -> str:
    """Path of the linux64 model binary inside an FMU."""
    return f"binaries/linux64/{model_identifier}.so"


def compile_shim(out_dir: str | Path, compiler: str | None = None) -> Path:
    """Compile ``status_shim.c`` into ``out_dir/status_shim.so``; :class:`ShimBuildError` if it can't."""
    cc = compiler or shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise ShimBuildError("no C compiler (cc or gcc) on PATH: the linux64 status shim cannot be built")
    target = Path(out_dir) / "status_shim.so"
    cmd = [cc, "-shared", "-fPIC", "-O2", "-Wall", "-o", str(target), str(SOURCE), "-ldl"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise ShimBuildError(f"{' '.join(cmd)} failed:\n{proc.stderr.strip()}")
    return target


def install_shim(fmu_path: str | Path, model_identifier: str) -> None:
    """Put the status shim in front of pythonfmu's linux64 binary of the ``.fmu`` at ``fmu_path`` (in place)."""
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
                raise ShimBuildError(f"{fmu_path.name} already holds {wrapped}: the shim is installed")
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
            raise ShimBuildError(f"{Path(fmu_path).name} has no status shim ({wrapped} is missing)")
        for item in src.infolist():
            if item.filename == binary:
                continue
            data = src.read(item.filename)
            if item.filename == wrapped:
                item.filename = binary
            dst.writestr(item, data)
    return Path(target)
