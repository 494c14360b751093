"""FMU archives are refused before extraction when they would unpack to more than the limit (master/archive.py)."""

import tempfile
import zipfile

import pytest

from rebcosim.master.archive import MAX_FMU_UNPACKED, ArchiveError, check_unpacked_size, max_fmu_unpacked
from rebcosim.master.errors import ConfigError
from rebcosim.master.registry import RegistryError, resolve_unit
from rebcosim.master.scenario import UnitSpec
from rebcosim.master.units import Unit

ZEROS = 8 * 2**20  # 8 MiB of zeros deflate to about 8 KiB: a tiny zip bomb


def bomb(path, io_fmus):
    """A working FMU (the IO source) with 8 MiB of zeros added under resources/."""
    path.write_bytes(io_fmus["source"].read_bytes())
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("resources/zeros.bin", bytes(ZEROS))
    return path


def test_the_default_limit_is_2_gib(monkeypatch):
    monkeypatch.delenv("REBCOSIM_MAX_FMU_UNPACKED", raising=False)
    assert max_fmu_unpacked() == MAX_FMU_UNPACKED == 2**31


def test_a_zip_bomb_is_refused_before_extraction(tmp_path, io_fmus, monkeypatch):
    fmu = bomb(tmp_path / "bomb.fmu", io_fmus)
    assert fmu.stat().st_size - io_fmus["source"].stat().st_size < ZEROS / 100  # the zeros are small on disk
    assert check_unpacked_size(fmu) > ZEROS  # accepted under the default limit
    monkeypatch.setenv("REBCOSIM_MAX_FMU_UNPACKED", str(2**20))  # 1 MiB: below the zeros alone
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))  # where fmpy would extract: must stay empty
    message = r"bomb\.fmu would unpack to 8\.\d MiB \(\d+ files\), more than the 1\.0 MiB an FMU may take"
    with pytest.raises(RegistryError, match=message):
        resolve_unit(UnitSpec(fmu="bomb.fmu"), tmp_path)
    with pytest.raises(ConfigError, match=r"unit 'u': .*bomb\.fmu would unpack to .*refused before extraction"):
        Unit("u", fmu)
    assert not any((tmp_path / "tmp").iterdir())


@pytest.mark.parametrize("text", ["two gigabytes", "0", "-5"])
def test_a_bad_limit_names_the_variable(monkeypatch, tmp_path, text):
    monkeypatch.setenv("REBCOSIM_MAX_FMU_UNPACKED", text)
    with pytest.raises(ArchiveError, match=f"REBCOSIM_MAX_FMU_UNPACKED = '{text}': expected a whole number of bytes"):
        max_fmu_unpacked()
