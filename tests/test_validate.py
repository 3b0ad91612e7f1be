"""``python -m sss.validate``: the published and exact cases, and how its verdict is made."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sss import validate


def test_validation_table_passes_against_the_published_values(capsys):
    """Every published or exact value within Z_FAIL = 4 standard errors of a 20,000-photon
    run (a 6e-5 two-sided chance per line for a correct engine), and the table lists them."""
    assert validate.main(["--photons", "20000", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    for source in ("van de Hulst 1980", "Giovanelli 1955", "Chandrasekhar H", "analytic (HK)"):
        assert source in out
    assert "largest |z|" in out and "(ok," in out


def test_a_table_row_fails_without_data_or_with_nan():
    """A table no bin of which saw a photon validates nothing, and a NaN value is no
    agreement: both rows get an infinite score (the run fails), not 0."""
    zero = np.zeros((1, 3, 2))
    row = validate._table_row("c", "BRDF", zero, zero, zero, "s")
    assert math.isinf(row[4]) and "no bin" in row[1]
    mc = np.full((1, 3, 2), 0.1)
    mc[0, 1, 1] = np.nan
    row = validate._table_row("c", "BRDF", mc, np.full_like(mc, 0.01), np.full_like(mc, 0.1), "s")
    assert math.isinf(row[4])
    same = np.full((1, 3, 2), 0.1)
    assert validate._table_row("c", "BRDF", same, same / 10, same, "s")[4] == 0.0


def test_a_nan_value_fails_the_run(monkeypatch, capsys):
    rows = [("case", "R_diffuse", math.nan, 0.01, 0.1, "src")]
    monkeypatch.setattr(validate, "_rows", lambda *args: iter(rows))
    assert validate.main(["--photons", "1000"]) == 1
    assert "FAIL" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv,name",
    [
        (["--photons", "10"], "--photons"),
        (["--photons", str(10**21)], "photons"),
        (["--seed", "-1"], "--seed"),
        (["--threads", "0"], "threads"),
        (["--photons", "many"], "--photons"),
    ],
)
def test_bad_arguments_exit_2_before_anything_runs(argv, name, capsys):
    with pytest.raises(SystemExit) as exc:
        validate.main(argv)
    assert exc.value.code == 2
    captured = capsys.readouterr()
    assert name in captured.err and "Traceback" not in captured.err
    assert captured.out == ""  # not even the table's header
