"""Roughness laws across tests: fits in U through each test's U(R_d), their Jacobians, honest
predictive intervals, the declared selection rule, and the command line that fits and uses
them (`jaxsph calibrate --law`, `jaxsph predict`, `jaxsph run --depth --slope`)."""

import csv
import json

import numpy as np
import pytest

from calibration import curves, laws, validation
from calibration.curves import Flow
from jaxsph.cli import main

H = np.array([0.04, 0.05, 0.07, 0.09, 0.1, 0.05, 0.06, 0.07, 0.08, 0.06, 0.07, 0.08])
S = np.array([0.004] * 5 + [0.003] * 4 + [0.002] * 3)


def _flows(u_data):
    n = len(u_data)
    return Flow(test_id=tuple(f"T{i}" for i in range(n)), role=("C",) * n, depth=H[:n],
                slope=S[:n], sphere_diameter=np.full(n, 0.024), u_data=np.asarray(u_data))


def _power_curves(u_data, k=0.4):
    """Stand-in U_i(R_d) = c_i R_d^-k with c_i = sqrt(g H S0) H^0.6 (no model), tabulated."""
    flows = _flows(u_data)
    rd = np.stack([curves.grid(0.024) for _ in H[:len(u_data)]])
    c = np.sqrt(9.81 * flows.depth * flows.slope)[:, None] * 40 * flows.depth[:, None] ** 0.6
    return curves.from_table(flows, rd, c * rd ** -k, -k * c * rd ** (-k - 1), "stand-in")


def _exact(f, theta):
    """U_data made by form f at theta through the stand-in curves (so the fit is exact)."""
    c0 = _power_curves(np.ones(len(H)))
    return laws.evaluate(f, theta, c0, np.arange(len(H)), c0.flows)[0]


@pytest.mark.parametrize("name", list(laws.ALL))
def test_each_forms_jacobian_is_its_derivative(name):
    f = laws.form(name)
    c = _power_curves(np.ones(len(H)))
    theta = {"constant": [np.log(0.01)], "depth": [np.log(0.001), -1.8],
             "depth-slope": [np.log(1e-4), -1.8, -0.4], "submergence": [-1.0, 1.0, 0.5],
             "ferguson": np.log([6.5, 2.5]), "log-law": [np.log(0.03)]}[name]
    idx = np.arange(len(H))
    _, jac, _ = laws.evaluate(f, theta, c, idx, c.flows)
    for k in range(len(theta)):
        e = np.zeros(len(theta))
        e[k] = 1e-6
        up = laws.evaluate(f, np.add(theta, e), c, idx, c.flows)[0]
        dn = laws.evaluate(f, np.subtract(theta, e), c, idx, c.flows)[0]
        np.testing.assert_allclose(jac[:, k], (up - dn) / 2e-6, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("name, theta", [("depth", [np.log(0.001), -1.8]),
                                         ("depth-slope", [np.log(1e-4), -1.8, -0.4]),
                                         ("ferguson", np.log([7.0, 3.0]))])
def test_a_law_that_made_the_data_is_fitted_back_exactly(name, theta):
    f = laws.form(name)
    c = _power_curves(_exact(f, theta))
    fit = laws.fit_law(f, c, np.arange(len(H)))
    np.testing.assert_allclose(fit.theta, theta, rtol=1e-6, atol=1e-8)
    assert fit.s < 1e-8 and fit.dof == len(H) - len(theta)
    assert fit.ranges["H"] == [0.04, 0.1] and fit.ranges["S0"] == [0.002, 0.004]


def test_the_90_percent_interval_covers_90_percent_of_new_flows():
    """Monte Carlo of the predictive interval (laws module docstring): relative noise of 10 %
    on U from a depth law, fitted to 8 tests, each draw predicting the 4 others. The nominal
    levels must hold (the t-quantile and the parameter term included); measured 0.90 and 0.68
    in 400 draws, with the residual term alone (no parameter term, normal quantile) 0.84."""
    rng = np.random.default_rng(0)
    f = laws.FORMS["depth"]
    truth = _exact(f, [np.log(0.001), -1.8])
    fit_idx, new_idx = np.arange(8), np.arange(8, 12)
    hits = {0.68: [], 0.9: []}
    for _ in range(400):
        c = _power_curves(truth * (1 + 0.1 * rng.standard_normal(len(H))))
        pred = laws.fit_law(f, c, fit_idx).predict(c, new_idx)
        ud = c.flows.u_data[new_idx]
        for level in hits:
            hits[level].append(np.mean((ud >= pred.lo[level]) & (ud <= pred.hi[level])))
    assert np.mean(hits[0.9]) == pytest.approx(0.9, abs=0.03)
    assert np.mean(hits[0.68]) == pytest.approx(0.68, abs=0.04)


def test_the_declared_rule_prefers_the_simpler_form_when_it_does_as_well():
    c = _power_curves(_exact(laws.FORMS["constant"], [np.log(0.01)]) * (
        1 + 0.02 * np.sin(np.arange(len(H)))))
    chosen, rms = validation.select(c, np.arange(len(H)))
    assert chosen.name == "constant" and set(rms) == set(laws.FORMS)
    nested = validation.nested_leave_one_out(c)
    s = validation.score(c, nested)
    assert s["n"] == len(H) and s["max_abs_U_error"] < 0.05
    assert {f.form.name for _, f in nested.values()} == {"constant"}


def test_folds_leave_out_what_they_say():
    c = _power_curves(np.ones(len(H)))
    for fit, pred in validation.leave_slope_out(c):
        assert len(np.unique(S[pred])) == 1 and S[pred][0] not in S[fit]
    (fit, pred), = validation.split(c, ["T0", "T4"])
    assert list(fit) == [0, 4] and len(pred) == 10
    with pytest.raises(ValueError, match="T99"):
        validation.split(c, ["T99"])


def test_calibrate_law_writes_the_law_and_its_validation_and_predict_uses_it(tmp_path, capsys):
    """The command line on six tests at the lattice column (about 25 s): law.json, the
    validation table and every form's scores; then `jaxsph predict` with that law, its
    refusals and its warning."""
    out = tmp_path / "law"
    tests = "S004H40,S004H70,S004H100,S003H50,S003H70,S002H80"
    # (d_p = 2 mm and S004H100 among the tests: the column of the other calibration tests, whose
    # compiled programs this reuses)
    assert main(["calibrate", "--law", "all", "--tests", tests, "--fit-tests", "all",
                 "--cross-validate", "--no-resolution", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "the declared rule picks" in text and "nested" in text and "ferguson" in text
    law = json.loads((out / "law.json").read_text())
    assert law["model"] == "lattice" and law["dp"] == 0.002 and law["datum"] == "crest"
    assert law["fit_tests"] == tests.split(",") and law["curves_error"] < 1e-3
    with open(out / "validation.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["use"] for r in rows] == ["predicted"] * 6  # nested leave-one-out
    assert set(validation.VALIDATION_COLUMNS) <= set(rows[0])
    for r in rows:
        assert float(r["U_lo"]) < float(r["U_lo68"]) < float(r["U_predicted"]) < float(
            r["U_hi68"]) < float(r["U_hi"])
    with open(out / "laws.csv") as f:
        table = list(csv.DictReader(f))
    assert {r["form"] for r in table} == set(laws.ALL) | {"default"}
    assert (out / "law_validation.png").stat().st_size > 10_000

    csv_out = tmp_path / "p.csv"
    assert main(["predict", "--depth", "0.065", "--slope", "0.0035", "--law",
                 str(out / "law.json"), "--out", str(csv_out)]) == 0
    text = capsys.readouterr().out
    assert "R_d = " in text and "90 %:" in text and "warning" not in text
    assert "# U = " in csv_out.read_text()
    assert main(["predict", "--depth", "0.2", "--slope", "0.0035", "--law",
                 str(out / "law.json"), "--out", str(csv_out)]) == 0
    assert "extrapolation" in capsys.readouterr().out
    assert main(["predict", "--depth", "0.065", "--slope", "0.0035", "--law",
                 str(out / "law.json"), "--dp", "0.004"]) == 2
    assert "d_p = 0.004 m" in capsys.readouterr().err


@pytest.mark.parametrize("text, message", [("not json", "is not JSON"),
                                           ('{"form": "depth"}', "lacks theta"),
                                           (None, "cannot read the law file")])
def test_a_bad_law_file_exits_2_with_the_reason(tmp_path, capsys, text, message):
    path = tmp_path / "law.json"
    if text is not None:
        path.write_text(text)
    assert main(["predict", "--depth", "0.065", "--slope", "0.0035", "--law", str(path)]) == 2
    assert message in capsys.readouterr().err
    assert main(["run", "--depth", "0.065", "--slope", "0.0035", "--law", str(path)]) == 2
    assert message in capsys.readouterr().err


def test_the_shipped_laws_load_and_were_fitted_to_all_twelve_tests():
    from calibration.predict import load_law

    for level, model, dp in (("column", "lattice", 0.002), ("sph", "sph", 0.004)):
        law = load_law(level=level)
        assert law.meta["model"] == model and law.meta["dp"] == dp
        assert len(law.meta["fit_tests"]) == 12 and law.meta["datum"] == "crest"


def test_a_prediction_has_finite_intervals_whatever_the_callers_float_width():
    """`jaxsph run` works in float32; the law's column and its dU/dR_d are taken in float64
    (in float32 the column's implicit gradient was NaN until `turbulence.harmonic_mean` was
    made reverse-mode safe; tests/test_turbulence_closure.py tests that)."""
    import jax

    from calibration.predict import load_law, predict_flow

    with jax.enable_x64(False):
        p = predict_flow(load_law(level="sph"), depth=0.065, slope=0.0035, profile=False)
    assert all(np.isfinite(p[k]) for k in ("R_d", "U", "U_lo", "U_hi", "U_lo68", "U_hi68"))
    assert p["U_lo"] < p["U_lo68"] < p["U"] < p["U_hi68"] < p["U_hi"]
