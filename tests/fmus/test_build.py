"""The FMU build: cache keys, parameter checks at build time, the CLI (no FMU is built here)."""

import pytest

from rebcosim.fmus import cli
from rebcosim.fmus.build import build_key, code_hash, normalise_parameters, parse_grid
from rebcosim.models.common import CouplingGrid


def test_grid_spellings_agree():
    grid = CouplingGrid(nw=10, nl=45, length=45e-3, width=4e-3)
    assert parse_grid("10x45") == parse_grid((10, 45)) == parse_grid(grid) == (10, 45)
    with pytest.raises(ValueError, match="NWxNL"):
        parse_grid("10*45")


def test_cache_key_covers_grid_parameters_and_code_but_not_defaults():
    base = build_key("peec", "10x45")
    assert build_key("peec", "10x45", {"field_peak": 5.0}) == base  # 5 T is the default: same FMU
    assert build_key("peec", "10x45", {"field_peak": 2.0}) != base
    assert build_key("peec", "20x90") != base
    assert build_key("sph", "10x45") != base
    assert len(code_hash("peec")) == 64


def test_a_coupling_grid_contributes_its_dimensions():
    grid = CouplingGrid(nw=10, nl=45, length=40e-3, width=4e-3)
    assert normalise_parameters("sph", {}, grid) == {"length": 40e-3}  # width is the default 4 mm


def test_unknown_or_invalid_parameters_fail_before_building():
    with pytest.raises(ValueError, match="has no parameter 'field_pek'"):
        normalise_parameters("peec", {"field_pek": 2.0})
    with pytest.raises(ValueError, match="parameter n_thickness_points = 2.5"):
        normalise_parameters("sph", {"n_thickness_points": 2.5})


def test_cli_reports_a_bad_parameter_with_exit_status_2(capsys, tmp_path):
    assert cli.main(["build", "peec", "--grid", "10x45", "--set", "field_rate=-1", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "field_rate" in err and "must be > 0" in err
    assert not list(tmp_path.iterdir())  # nothing written


def test_cli_lists_parameters_with_units(capsys):
    assert cli.main(["params", "sph"]) == 0
    out = capsys.readouterr().out
    assert "yield_stress" in out and "[Pa]" in out and "dx" in out
