"""Fixtures of the master's tests: small pythonfmu units built once per test session.

``io_fmus`` builds the IO test units of ``tests/master/io_units/`` (vector ports ``theta[1..4]`` and
``F[1..4]``, parameters of every FMI type, pickled state), used by the scenario, recorder, checkpoint,
SSP and CLI tests.
"""

from pathlib import Path

import pytest

IO_UNITS = Path(__file__).resolve().parent / "io_units"


def build_io_fmus(out_dir: Path) -> dict[str, Path]:
    """Build the IO test FMUs into ``out_dir``: {"source": IoVecSource.fmu, "sink": IoVecSink.fmu}."""
    from pythonfmu.builder import FmuBuilder

    paths = {}
    for key, script in (("source", "io_vec_source.py"), ("sink", "io_vec_sink.py")):
        paths[key] = Path(
            FmuBuilder.build_FMU(IO_UNITS / script, dest=out_dir, canGetAndSetFMUstate=True, canSerializeFMUstate=True)
        )
    return paths


@pytest.fixture(scope="session")
def io_fmus(tmp_path_factory) -> dict[str, Path]:
    return build_io_fmus(tmp_path_factory.mktemp("io_fmus"))
