"""`--fidelity auto`: choosing the cheapest measured level within a tolerance."""

import json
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
        {"level": "2d-periodic", "dp": 0.004, "length_over_h": "", "columns": 10,
         "sph_scheme": "consistent", "scheme": "leapfrog C=1", "cpu_s_per_test": 300.0,
         "error_bound": 0.02, "tests": 1, "sim_time": 30.0, "window": 5.0},  # as `calibrate` runs
        {"level": "2d-periodic", "dp": 0.004, "length_over_h": 4.0, "cpu_s_per_test": 250.0,
         "error_bound": 0.02, "tests": 1},  # the spec's scheme (k17), which `calibrate` does not
        # build
        {"level": "2d-periodic", "dp": 0.003, "length_over_h": 2.0, "cpu_s_per_test": 200.0,
         "error_bound": 0.01, "tests": 1},  # a domain length `calibrate` does not build
        {"level": "2d-periodic", "dp": 0.005, "length_over_h": 2.0, "scheme": "leapfrog C=1",
         "cpu_s_per_test": 50.0, "error_bound": 0.04, "tests": 1, "sim_time": 40.0,
         "window": 5.0},  # a scheme `calibrate` does not build (a table before the 2D scheme
        # was recorded: k17)
    ],
}


@pytest.mark.parametrize("command, tol, level, dp", [
    ("run", 0.5, "continuum", 0.002), ("run", 0.1, "lattice", 0.004),
    ("run", 0.07, "lattice", 0.002), ("run", 0.05, "2d-periodic", 0.005),
    ("run", 0.03, "2d-periodic", 0.003), ("calibrate", 0.05, "2d-periodic", 0.004)])
def test_the_cheapest_level_within_the_tolerance_is_chosen(command, tol, level, dp):
    c = fidelity.choose(tol, table=TABLE, command=command)
    assert (c.level, c.dp) == (level, dp)
    assert c.error_bound <= tol
    assert "cheapest" in c.reason and f"{100 * tol:g} %" in c.reason


def test_a_2d_choice_says_how_it_was_measured():
    c = fidelity.choose(0.05, table=TABLE)
    assert (c.integrator, c.cfl, c.length_over_h, c.sim_time, c.window) == (
        "leapfrog", 1.0, 2.0, 40.0, 5.0)
    text = fidelity.describe(c)
    assert "k17 scheme, the leapfrog integrator at C = 1, L = 2 H, a steady run of 40 s" in text
    cal = fidelity.choose(0.05, table=TABLE, command="calibrate")
    assert (cal.sph_scheme, cal.integrator, cal.cfl, cal.columns, cal.length_over_h) == (
        "consistent", "leapfrog", 1.0, 10, None)
    assert "consistent scheme, the leapfrog integrator at C = 1, L = 10 d_p" in fidelity.describe(
        cal)
    assert fidelity.choose(0.5, table=TABLE).integrator is None  # a column has no scheme
    with pytest.raises(fidelity.FidelityError, match="unknown scheme"):
        fidelity.parse_scheme("euler C=1")


def test_run_fills_the_unset_options_with_the_measured_ones(capsys):
    import argparse

    from jaxsph.cli import _run_as_measured

    def unset(**given):
        return argparse.Namespace(**{**dict(scheme=None, integrator=None, cfl=None, length=None,
                                            columns=None, init=None, time=None,
                                            average_from=None, boundary="periodic"), **given})

    c = fidelity.choose(0.05, table=TABLE)
    args = unset()
    _run_as_measured(args, c)
    assert (args.scheme, args.integrator, args.cfl, args.length, args.columns, args.init,
            args.time, args.average_from) == ("k17", "leapfrog", 1.0, 2.0, None, "column", 40.0,
                                              35.0)
    assert capsys.readouterr().out == ""
    args = unset(cfl=0.25, init="rest", time=10.0)
    _run_as_measured(args, c)  # what the user set stays, and the differences are said
    assert (args.cfl, args.init, args.time, args.average_from) == (0.25, "rest", 10.0, None)
    out = capsys.readouterr().out
    assert "--cfl 0.25 (measured: 1)" in out and "--init rest (measured: column)" in out
    # an entry measured in 10 particle columns: --columns is filled in, not --length
    cal = fidelity.choose(0.05, table=TABLE, command="calibrate")
    args = unset()
    _run_as_measured(args, cal)
    assert (args.scheme, args.columns, args.length, args.time, args.average_from) == (
        "consistent", 10, None, 30.0, 25.0)
    args = unset(length=4.0, scheme="k17")
    _run_as_measured(args, cal)
    assert args.columns is None
    out = capsys.readouterr().out
    assert "--length 4.0 (measured: --columns 10)" in out and "--scheme k17" in out


def test_a_tolerance_nothing_meets_gives_the_most_accurate_level_and_says_so():
    c = fidelity.choose(0.001, table=TABLE, command="calibrate")
    # the L = 2H entry is more accurate but `calibrate` cannot build it (only the consistent
    # scheme's leapfrog in 10 columns)
    assert (c.level, c.dp) == ("2d-periodic", 0.004)
    assert "no measured level that this command builds" in c.reason
    assert fidelity.choose(0.001, table=TABLE).dp == 0.003  # `run` builds any L


def test_a_fixed_dp_restricts_the_choice_and_bad_input_is_explained():
    assert fidelity.choose(0.5, dp=0.004, table=TABLE).level == "lattice"
    with pytest.raises(fidelity.FidelityError, match="no measured model level at d_p"):
        fidelity.choose(0.5, dp=0.006, table=TABLE)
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
        assert e.get("rd_error_bound", 0) >= 0
    # the continuum column is the reference in U: its own bound is zero
    assert [e["level"] for e in levels if e["error_bound"] == 0] == ["continuum"]


def test_the_shipped_table_was_measured_with_todays_defaults():
    """The table records the defaults it was measured with (scheme, near-bed options, datum,
    loss, sound-speed rule, run length); a default changed since means the table is stale:
    rerun benchmarks/speed_accuracy.py (docs/results.md, speed against accuracy)."""
    recorded = fidelity.load()["defaults"]
    assert recorded == json.loads(json.dumps(fidelity.code_defaults()))


def test_run_s004h50_auto_names_the_level_it_chose_and_why(tmp_path, capsys):
    assert main(["run", "S004H50", "--fidelity", "auto", "--tolerance", "0.02", "--out",
                 str(tmp_path / "auto.h5"), "--no-figures", "--quiet"]) == 0
    text = capsys.readouterr().out
    line = next(t for t in text.splitlines() if t.startswith("fidelity auto:"))
    choice = fidelity.choose(0.02, depth=0.05)
    assert fidelity.describe(choice) == line
    assert "within the tolerance 2 %" in line and "CPU-s per test" in line
    assert "jaxsph/data/fidelity.json" in line


def test_calibrate_is_held_to_the_calibrated_rd_and_run_to_u():
    table = {"reference": "the converged model", "levels": [
        {"level": "continuum", "dp": 0.002, "cpu_s_per_test": 1.0, "error_bound": 0.0,
         "rd_error_bound": 0.04, "tests": 12},
        {"level": "lattice", "dp": 0.002, "cpu_s_per_test": 2.0, "error_bound": 0.005,
         "rd_error_bound": 0.01, "tests": 12},
        {"level": "2d-periodic", "dp": 0.004, "columns": 10, "sph_scheme": "consistent",
         "scheme": "leapfrog C=1", "sim_time": 8.0, "window": 4.0, "sound_speed": "rule",
         "asymptote": True, "cpu_s_per_test": 30.0, "error_bound": 0.003,
         "rd_error_bound": 0.005, "tests": 12},
        {"level": "2d-periodic", "dp": 0.004, "columns": 10, "sph_scheme": "consistent",
         "scheme": "leapfrog C=1", "sim_time": 30.0, "window": 5.0, "sound_speed": 16.0,
         "asymptote": False, "cpu_s_per_test": 90.0, "error_bound": 0.002,
         "rd_error_bound": 0.004, "tests": 2}]}
    assert fidelity.choose(0.02, table=table).level == "continuum"
    assert "0 % in U at a fixed R_d" in fidelity.choose(0.02, table=table).reason
    cal = fidelity.choose(0.02, table=table, command="calibrate")
    assert cal.level == "lattice" and "in the calibrated R_d" in cal.reason
    # the calibration's runs (c_0 rule, asymptote) only `calibrate` builds; a fixed c_0 only `run`
    cal = fidelity.choose(0.006, table=table, command="calibrate")
    assert (cal.level, cal.sim_time, cal.sound_speed) == ("2d-periodic", 8.0, "rule")
    run = fidelity.choose(0.02, dp=0.004, table=table)  # the 8 s runs are not `run`'s
    assert (run.level, run.sim_time, run.sound_speed) == ("2d-periodic", 30.0, 16.0)
    assert "c_0 = 16 m/s" in fidelity.describe(run)


def test_the_reference_spread_is_added_to_every_bound():
    """With a 2D reference whose realisations spread by 3 %, the 4 mm lattice (8 %) no longer
    meets a 10 % tolerance (it did without the spread), and the reason says why."""
    assert fidelity.choose(0.1, table=TABLE).dp == 0.004
    table = dict(TABLE, reference_spread=0.03)
    c = fidelity.choose(0.1, table=table)
    assert (c.level, c.dp) == ("lattice", 0.002)  # 6 % + 3 % <= 10 %, the cheapest left
    assert c.error_bound == pytest.approx(0.09)
    assert "3 % realisation spread" in c.reason
    c = fidelity.choose(0.02, table=table)  # nothing within 2 %: the most accurate, said so
    assert c.dp == 0.003 and "no measured level" in c.reason
