"""An FMU archive checked before anything of it is read, extracted or loaded: its unpacked size, its member
names and this platform's model binary.

An FMU is a zip archive, and a small one can unpack to far more than a disk holds (a "zip bomb": a long run of
zeros deflates about a thousandfold). :func:`check_unpacked_size` refuses an archive whose members declare more
than :func:`max_fmu_unpacked` bytes in all. The declared sizes bound what extraction writes: Python's zipfile,
which fmpy extracts with, stops reading a member at its declared size (and then fails its CRC check).

:func:`binary_problems` finds what would otherwise fail only when the unit is instantiated, as an internal error
without the unit's name: a member whose name is an absolute path or climbs out of the extraction folder (``..``),
no model binary for this platform under the FMU's modelIdentifier (FMI 2.0 §2.3:
``binaries/<platform>/<modelIdentifier>.<so|dll|dylib>``), or one that is not a shared library for this machine
(not ELF, the wrong word size or machine, cut short, or failing its zip CRC).
"""

from __future__ import annotations

import os
import platform
import struct
import zipfile
from pathlib import Path

#: the most an FMU archive may unpack to [bytes] unless ``$REBCOSIM_MAX_FMU_UNPACKED`` says otherwise: 2 GiB,
#: about a hundred times the tape's FMUs with their bundled code
MAX_FMU_UNPACKED = 2 * 1024**3
ENV_LIMIT = "REBCOSIM_MAX_FMU_UNPACKED"


class ArchiveError(ValueError):
    """An FMU archive cannot be read, or would unpack to more than the limit; the message names the file."""


def max_fmu_unpacked() -> int:
    """The unpacked-size limit [bytes]: ``$REBCOSIM_MAX_FMU_UNPACKED`` (a whole number ≥ 1) or the default.

    >>> max_fmu_unpacked() == MAX_FMU_UNPACKED or ENV_LIMIT in os.environ
    True
    """
    text = os.environ.get(ENV_LIMIT, "").strip()
    if not text:
        return MAX_FMU_UNPACKED
    try:
        limit = int(text)
    except ValueError:
        limit = 0
    if limit < 1:
        raise ArchiveError(f"{ENV_LIMIT} = {text!r}: expected a whole number of bytes ≥ 1")
    return limit


def check_unpacked_size(path: str | Path) -> int:
    """The bytes an FMU archive unpacks to; :class:`ArchiveError` when more than :func:`max_fmu_unpacked`."""
    try:
        with zipfile.ZipFile(path) as archive:
            members = archive.infolist()
    except (OSError, zipfile.BadZipFile) as exc:
        raise ArchiveError(f"{path} is not a readable FMU archive ({exc})") from None
    total, limit = sum(m.file_size for m in members), max_fmu_unpacked()
    if total > limit:
        raise ArchiveError(
            f"{path} would unpack to {total / 2**20:.1f} MiB ({len(members)} files), more than the "
            f"{limit / 2**20:.1f} MiB an FMU may take; refused before extraction ({ENV_LIMIT}, in bytes, raises "
            "the limit)"
        )
    return total


#: e_machine of the ELF header (System V ABI) for the machines fmpy's ``linux64`` binaries are built for
_ELF_MACHINES = {"x86_64": 62, "aarch64": 183}


def binary_problems(path: str | Path, model_identifier: str) -> list[str]:
    """What is wrong with an FMU archive's member names and its model binary for this platform ([] when nothing).

    Only linux64 binaries are looked into (the ELF header and the section table's extent); on other platforms
    the binary is only required to exist.
    """
    import fmpy

    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
        problems = [
            f"the archive member {name!r} has an absolute path or climbs out of the FMU folder (..)"
            for name in names
            if name.startswith(("/", "\\")) or (len(name) > 1 and name[1] == ":") or ".." in Path(name).parts
        ]
        binary = f"binaries/{fmpy.platform}/{model_identifier}{fmpy.sharedLibraryExtension}"
        if binary not in names:
            found = sorted(n for n in names if n.startswith(f"binaries/{fmpy.platform}/") and not n.endswith("/"))
            hint = f"it has {', '.join(found)}" if found else f"it has no binaries for {fmpy.platform}"
            problems.append(f"no model binary {binary} (modelIdentifier {model_identifier!r}, FMI 2.0 §2.3); {hint}")
            return problems
        try:
            data = archive.read(binary)  # checks the member's CRC
        except (zipfile.BadZipFile, OSError) as exc:
            return problems + [f"the model binary {binary} is damaged in the archive ({exc})"]
    if fmpy.platform == "linux64":
        problem = _elf_problem(data)
        if problem:
            problems.append(f"the model binary {binary} {problem}")
    return problems


def _elf_problem(data: bytes) -> str | None:
    """Why ``data`` is not a 64-bit little-endian ELF shared library for this machine (None when it is)."""
    if len(data) < 64 or data[:4] != b"\x7fELF":
        return f"is not a shared library (no ELF header; {len(data)} bytes)"
    if data[4] != 2 or data[5] != 1:
        return "is not a 64-bit little-endian ELF file"
    e_type, e_machine = struct.unpack_from("<HH", data, 16)
    if e_type != 3:  # ET_DYN
        return f"is an ELF file of type {e_type}, not a shared library (3)"
    machine = _ELF_MACHINES.get(platform.machine())
    if machine is not None and e_machine != machine:
        return f"is built for ELF machine {e_machine}, not this {platform.machine()} ({machine})"
    (e_shoff,) = struct.unpack_from("<Q", data, 40)
    e_shentsize, e_shnum = struct.unpack_from("<HH", data, 58)
    if e_shoff + e_shentsize * e_shnum > len(data):
        return f"is cut short ({len(data)} bytes; its section table ends at byte {e_shoff + e_shentsize * e_shnum})"
    return None
