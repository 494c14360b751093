"""The unpacked size of an FMU archive, checked before anything of it is read or extracted.

An FMU is a zip archive, and a small one can unpack to far more than a disk holds (a "zip bomb": a long run of
zeros deflates about a thousandfold). :func:`check_unpacked_size` refuses an archive whose members declare more
than :func:`max_fmu_unpacked` bytes in all. The declared sizes bound what extraction writes: Python's zipfile,
which fmpy extracts with, stops reading a member at its declared size (and then fails its CRC check).
"""

from __future__ import annotations

import os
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
