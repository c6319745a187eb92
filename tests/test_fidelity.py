"""`--fidelity auto`: choosing the cheapest measured level within a tolerance."""

import math

import pytest

from jaxsph import fidelity
from jaxsph.cli import main

# a made-up table in the shipped file's format (the shipped numbers are tested separately below)
TABLE = {
    "error": "max |U - U_2D| / U_2D",
    "levels": [
        {"level": "continuum", "dp": 0.002, "length_over_h": "", "cpu_s_per_test": 1.0,
         "error_bound": 0.30, "tests": 1},
        {"level": "lattice", "dp": 0.004, "length_over_h": "", "cpu_s_per_test": 2.0,
         "error_bound": 0.08, "tests": 1},
        {"level": "lattice", "dp": 0.002, "length_over_h": "", "cpu_s_per_test": 3.0,
         "error_bound": 0.06, "tests": 1},
        {"level": "2d-periodic", "dp": 0.004, "length_over_h": 4.0, "cpu_s_per_test": 300.0,
         "error_bound": 0.02, "tests": 1},
        {"level": "2d-periodic", "dp": 0.003, "length_over_h": 2.0, "cpu_s_per_test": 200.0,
         "error_bound": 0.01, "tests": 1},  # a domain length the commands do not build
    ],
}


@pytest.mark.parametrize("tol, level, dp", [(0.5, "continuum", 0.002), (0.1, "lattice", 0.004),
                                            (0.07, "lattice", 0.002),
                                            (0.05, "2d-periodic", 0.004)])
def test_the_cheapest_level_within_the_tolerance_is_chosen(tol, level, dp):
    c = fidelity.choose(tol, table=TABLE)
    assert (c.level, c.dp) == (level, dp)
    assert c.error_bound <= tol
    assert "cheapest" in c.reason and f"{100 * tol:g} %" in c.reason


def test_a_tolerance_nothing_meets_gives_the_most_accurate_level_and_says_so():
    c = fidelity.choose(0.001, table=TABLE)
    # the L = 2H entry is more accurate but cannot be built by the commands (L = 4H)
    assert (c.level, c.dp) == ("2d-periodic", 0.004)
    assert "no measured level that this command builds" in c.reason


def test_a_fixed_dp_restricts_the_choice_and_bad_input_is_explained():
    assert fidelity.choose(0.5, dp=0.004, table=TABLE).level == "lattice"
    with pytest.raises(fidelity.FidelityError, match="no measured model level at d_p"):
        fidelity.choose(0.5, dp=0.005, table=TABLE)
    with pytest.raises(fidelity.FidelityError, match="positive fraction"):
        fidelity.choose(-1.0, table=TABLE)


def test_a_shallow_flow_rules_out_spacings_that_leave_too_few_rows():
    # H = 30 mm: d_p = 4 mm gives 8 rows (< 10), so the 4 mm entries are out
    c = fidelity.choose(0.1, depth=0.03, table=TABLE)
    assert (c.level, c.dp) == ("lattice", 0.002)
    with pytest.raises(fidelity.FidelityError, match="at least 10 rows"):
        fidelity.choose(0.1, depth=0.01, table=TABLE)


def test_run_with_fidelity_auto_reports_its_choice_and_runs_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(fidelity, "load", lambda path=None: TABLE)
    out = tmp_path / "auto.h5"
    assert main(["run", "--all", "--fidelity", "auto", "--tolerance", "0.1", "--out",
                 str(out)]) == 0
    text = capsys.readouterr().out
    assert "fidelity auto: SPH lattice column at d_p = 4 mm" in text
    assert text.count(" ok") == 12
    assert main(["run", "--all", "--fidelity", "auto", "--dp", "0.005"]) == 2


def test_the_shipped_bounds_are_measured_entries():
    table = fidelity.load()
    assert "speed_accuracy.py" in table["source"]
    levels = table["levels"]
    assert {e["level"] for e in levels} >= {"continuum", "lattice", "2d-periodic"}
    for e in levels:
        assert e["error_bound"] >= 0 and math.isfinite(e["error_bound"])
        assert e["cpu_s_per_test"] > 0 and e["tests"] >= 1
    # the finest 2D result is the reference: its own bound is zero, every other is larger
    assert min(e["error_bound"] for e in levels) == 0
