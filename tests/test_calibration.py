"""The calibration package: data checks, losses, twins recovered by both methods at every model
level, twelve-at-once equals separate, the power laws, the command line.

Compiled programs are few on purpose (each costs 10-30 s on a busy 2-core CPU): the column tests
share the command line's default configurations and batches padded to 12 members, so one program
per column model serves the sweeps of one test, the descents and the twins. Tolerances sit beside
each case, with the value measured when they were set.
"""

import csv
import json

import h5py
import jax
import numpy as np
import pytest

from calibration import analysis, data, fit, losses
from calibration.cli import LATTICE_SCHEME
from calibration.models import ColumnModel, Evaluation, column_depth, make_targets, synthesise
from calibration.outputs import COLUMNS
from calibration.sph import SphModel
from jaxsph.cases import flume_cases
from jaxsph.cli import main
from jaxsph.columns import ColumnConfig
from jaxsph.datum import Datum

# the command line's default column configurations (so the tests reuse its compiled programs):
# the flume tests in the default datum (crest) need 0.125 m of rows
DEPTH = column_depth(data.reconstructions())
MODELS = {m: ColumnModel(ColumnConfig(model=m, dp=0.002, max_depth=DEPTH,
                                       **({"scheme": LATTICE_SCHEME} if m == "lattice" else {})))
          for m in ("continuum", "lattice")}
TRUE_RD = 0.0087  # off every sweep grid: 0.024 (k + 1) / 12 and its refinements
START_RD = 0.02


# --- data ---


def _write(path, text):
    path.write_text(text)
    return path


GOOD = "z,u\n0.005,0.20\n0.010,0.25\n0.020,0.30\n0.030,0.32\n"


@pytest.mark.parametrize("text, message", [
    ("z,u\n0.005,0.2\n0.004,0.25\n0.02,0.3\n", "z must increase strictly, but line 3"),
    ("z,u\n0.005,0.2\n0.01,nan\n0.02,0.3\n", "u is not a finite number at line 3"),
    ("z,u\n0.005,0.2\n0.01,0.25\n0.045,0.3\n", "above the water surface at H = 0.04"),
    ("z,u\n0.005,0.2\n0.01,0.25\n", "has 2 point(s); at least 3 are needed"),
    ("z,velocity\n0.005,0.2\n0.01,0.25\n0.02,0.3\n", "missing column(s) 'u'"),
    ("z,u\n0.0,0.0\n0.01,0.25\n0.02,0.3\n", "is not above the datum (the sphere crests)"),
    ("z,u\n0.005,0.2\n0.01,fast\n0.02,0.3\n", "u = 'fast' is not a number"),
    ("", "is empty"),
], ids=["non-monotone", "nan", "above-H", "too-few", "missing-column", "at-bed", "not-a-number",
        "empty"])
def test_bad_csv_profile_raises_a_message_that_says_what_to_fix(tmp_path, text, message):
    path = _write(tmp_path / "p.csv", text)
    with pytest.raises(data.ProfileError) as err:
        data.load_profile(path, depth=0.04, slope=0.004)
    assert message in str(err.value)


@pytest.mark.parametrize("kind, message", [
    ("missing", "does not exist"), ("folder", "is a folder"),
    ("binary", "is not a text CSV file"), ("truncated-hdf5", "cannot be read"),
])
def test_a_profile_file_that_cannot_be_used_is_named_with_what_to_do(tmp_path, kind, message):
    path = tmp_path / "profile.h5"
    if kind == "folder":
        path.mkdir()
    elif kind == "binary":
        path.write_bytes(bytes(range(256)) * 4)
    elif kind == "truncated-hdf5":
        with h5py.File(path, "w") as f:
            f["z"], f["u"] = np.linspace(0.005, 0.035, 500), np.linspace(0.2, 0.3, 500)
        path.write_bytes(path.read_bytes()[:3000])
    with pytest.raises(data.ProfileError) as err:
        data.load_profile(path, depth=0.04, slope=0.004)
    assert message in str(err.value) and str(path) in str(err.value)


def test_hdf5_profile_without_z_and_u_datasets_is_rejected_and_a_good_one_loads(tmp_path):
    bad = tmp_path / "bad.h5"
    with h5py.File(bad, "w") as f:
        f["height"] = [0.005, 0.01, 0.02]
        f["u"] = [0.2, 0.25, 0.3]
    with pytest.raises(data.ProfileError, match=r"missing HDF5 dataset\(s\) z .*found \['height'"):
        data.load_profile(bad, depth=0.04, slope=0.004)
    good = tmp_path / "good.h5"
    with h5py.File(good, "w") as f:
        f["z"] = [0.004, 0.009, 0.019]
        f["u"] = [0.2, 0.25, 0.3]
    p = data.load_profile(good, depth=0.04, slope=0.004, datum=Datum("crest", 0.001))
    np.testing.assert_allclose(p.z, [0.004, 0.009, 0.019], rtol=0, atol=1e-15)  # as in the file
    assert p.datum == Datum("crest", 0.001)  # (the model's z is z + R_d - 0.001)
    assert not p.reconstructed and p.reference == "good.h5"


@pytest.mark.parametrize("datum, text, message", [
    (Datum("bed"), "z,u\n0.0,0.0\n0.01,0.25\n0.02,0.3\n", "not above the zero-velocity plane"),
    (Datum("crest", 0.03), GOOD, "beyond the sphere"),
    (Datum("crest", 0.04), GOOD, "as deep as the flow depth"),
])
def test_bad_datum_input_is_refused_with_what_to_change(tmp_path, datum, text, message):
    with pytest.raises(data.ProfileError, match=message):
        data.load_profile(_write(tmp_path / "p.csv", text), depth=0.04, slope=0.004,
                          datum=datum, sphere_diameter=0.05 if datum.offset == 0.04 else 0.024)
    with pytest.raises(ValueError, match="a distance below the sphere crests"):
        Datum("bed", 0.002)


def test_csv_profile_loads_with_comments_and_its_depth_mean_is_the_trapezoid_rule(tmp_path):
    path = _write(tmp_path / "m.csv", "# PIV\n" + GOOD)
    above = 0.005 * 0.225 + 0.01 * 0.275 + 0.01 * 0.31 + 0.01 * 0.32  # constant above 0.03 m
    # datum bed: trapezoids from u(0) = 0 on the zero-velocity plane, over H = 0.04 m
    p = data.load_profile(path, depth=0.04, slope=0.004, datum="bed")
    assert p.bulk_velocity == pytest.approx((0.5 * 0.005 * 0.2 + above) / 0.04, rel=1e-12)
    # datum crest (the default): the flow does not stop at the crests; the lowest u held down
    p = data.load_profile(path, depth=0.04, slope=0.004)
    assert p.bulk_velocity == pytest.approx((0.005 * 0.2 + above) / 0.04, rel=1e-12)
    # the traced twin of the rule, which the calibration compares a model's profile by
    for hold, ref in ((0.0, 0.5 * 0.005 * 0.2 + above), (1.0, 0.005 * 0.2 + above)):
        z, u = jax.numpy.asarray(p.z), jax.numpy.asarray(p.u)
        got = losses.depth_mean(z, u, jax.numpy.ones(4, bool), 0.04, hold)
        assert float(got) == pytest.approx(ref / 0.04, rel=1e-12)


def test_reconstructions_carry_the_measured_bulk_velocity_and_say_they_are_reconstructions(
        tmp_path):
    profs = data.reconstructions()
    assert [p.test_id for p in profs] == [c.test_id for c in flume_cases()]
    for p, c in zip(profs, flume_cases(), strict=True):
        assert p.reconstructed and "RECONSTRUCTION" in p.label
        assert p.reference == data.RECONSTRUCTION
        assert len(p.z) == 20 and p.role == c.role
        # midpoint samples of the clipped log law: their mean is the depth mean U to 0.5 %
        assert np.mean(p.u) == pytest.approx(c.bulk_velocity, rel=5e-3)
    path = data.write_profile_csv(profs[0], tmp_path / "ref.csv")
    text = open(path).read()
    assert "RECONSTRUCTION" in text and "NOT a measurement" in text
    back = data.load_profile(path, depth=profs[0].depth, slope=profs[0].slope)
    np.testing.assert_allclose(back.u, profs[0].u, rtol=1e-7)


# --- losses ---


def test_loss_zones_and_the_finite_difference_gradient():
    z = np.linspace(0.002, 0.04, 20)
    mask = np.ones(20, bool)
    u_ref = 3.0 * z + 50.0 * z**2
    # second-order differences are exact for a quadratic, also on uneven points
    zu = np.sort(np.r_[z[:10], z[10:] + 0.0007 * np.sin(np.arange(10))])
    g = losses.finite_gradient(zu, 3.0 * zu + 50.0 * zu**2, mask)
    np.testing.assert_allclose(g[1:-1], 3.0 + 100.0 * zu[1:-1], rtol=1e-9)
    # a model 0.01 m/s too fast only in the lower 20 % of the depth
    u_mod = u_ref + np.where(z <= 0.2 * 0.04, 0.01, 0.0)
    m = losses.profile_errors(z, u_ref, u_mod, mask=mask, depth=0.04)
    assert float(m["mae_u_lower"]) == pytest.approx(0.01, abs=1e-15)
    assert float(m["mae_u_middle"]) == 0.0 and float(m["mae_u_upper"]) == 0.0
    assert float(m["mae_u"]) == pytest.approx(0.01 * np.mean(z <= 0.008), abs=1e-15)
    # padded points do not count, and the loss is differentiable
    zp, up = np.r_[z, 0.05, 0.06], np.r_[u_ref, 9.0, 9.0]
    mp = np.r_[mask, False, False]
    shift = jax.jit(lambda c: losses.profile_errors(zp, up, up + c, mask=mp, depth=0.04)["mae_u"])
    assert float(shift(0.003)) == pytest.approx(0.003, abs=1e-15)
    assert float(jax.grad(shift)(0.003)) == pytest.approx(1.0, abs=1e-12)


# --- twins: a profile made by the model at a known R_d, recovered from a distant start ---


@pytest.mark.parametrize("level", [pytest.param("continuum", marks=pytest.mark.slow),
                                   "lattice"])  # (the fitting is the same code for both: 11 s)
def test_column_twin_is_recovered_by_sweep_and_by_gradient_descent(level):
    """Guards the column levels' sweep and descent on a twin of known R_d (the continuum variant is
    slow, about 11 s: its fitting code is the lattice variant's)."""
    model = MODELS[level]
    twin = synthesise(model, TRUE_RD, data.reconstruction("S004H40"))
    swept = fit.sweep(model, [twin])[0]
    assert swept.rd == pytest.approx(TRUE_RD, rel=2e-3)  # measured: 1e-3 (lattice)
    descended = fit.descend(model, [twin], rd0=START_RD)[0]
    assert descended.rd == pytest.approx(TRUE_RD, rel=5e-3)  # measured: 1e-3
    assert descended.history["rd"][0] == pytest.approx(START_RD, rel=1e-12)
    assert descended.metrics["mae_u"] < 2e-4  # m/s; 1e-4 measured, 0.05 at the start
    # the bulk loss recovers it too
    bulk = fit.descend(model, [twin], rd0=START_RD, loss="bulk")[0]
    assert bulk.rd == pytest.approx(TRUE_RD, rel=5e-3)  # measured: 1e-3


def test_a_column_evaluates_its_objective_alone_unless_asked_for_the_gradient():
    # (the programs the test above compiled: the sweep's, the descent's)
    model = MODELS["lattice"]
    p = data.reconstruction("S004H40")
    w = losses.loss_weights("mae")
    rd = np.array([0.0087, 0.0087 * (1 - 1e-5), 0.0087 * (1 + 1e-5)])
    plain = model.evaluate(rd, make_targets([p], repeats=3), w)
    full = model.evaluate(rd, make_targets([p], repeats=3), w, gradient=True)
    np.testing.assert_allclose(plain.objective, full.objective, rtol=1e-12, atol=0)
    assert np.all(np.isnan(plain.grad)) and np.all(np.isfinite(full.grad))
    central = (full.objective[2] - full.objective[1]) / (2e-5 * 0.0087)
    assert full.grad[0] == pytest.approx(central, rel=1e-4)


@pytest.mark.slow  # (85 to 145 s, compiling; the default run keeps its 10 minutes and checks a
# reverse-mode rollout gradient against central differences in tests/test_gradients.py)
def test_the_2d_rollout_gradient_is_the_slope_of_its_objective_in_both_datums():
    """The reverse-mode gradient through the particle solver carries the scene's own
    dependence on R_d (in the crest datum the model is H + R_d deep): against central
    differences of the same objective and the lattice column's sign, crest and bed datum in one
    batch (85 to 145 s, most of it compiling). Held to the scene, it had the wrong sign in the
    crest datum. Measured: crest 7.70 against 8.00 (column 7.58), bed 10.96 against 11.41, in a
    channel of 10 columns as in one of 40."""
    model = SphModel(dp=0.004, spinup=0.01, average=0.01, bucket=2, gradient_bucket=2,
                     columns=10)
    profs = [data.reconstruction("S004H40"), data.reconstruction("S004H40", datum=Datum("bed"))]
    t, w, rd, h = make_targets(profs), losses.loss_weights("bulk"), 0.012, 2e-4
    ev = model.evaluate(np.full(2, rd), t, w, gradient=True)
    central = (model.evaluate(np.full(2, rd + h), t, w).objective
               - model.evaluate(np.full(2, rd - h), t, w).objective) / (2 * h)
    assert np.all(ev.ok) and np.all(central > 0)  # U above the measured: more roughness helps
    assert np.all(np.isfinite(ev.metrics["grad_column"]))
    np.testing.assert_array_equal(np.sign(ev.grad), np.sign(ev.metrics["grad_column"]))
    np.testing.assert_allclose(ev.grad, central, rtol=0.1)  # measured: 3.9 % and 3.9 % below


@pytest.mark.slow  # (22 to 35 s; the default run must stay under 10 minutes)
def test_sph_twin_is_recovered_by_the_sweep():
    """Guards the sweep of the 2D rollout objective on a twin made by the same 2D model (about 30 s
    on the 2-core CPU)."""
    # a small coarse scene: H = 0.04 m, d_p = 4 mm (520 particles), lattice-column start,
    # spin-up 0.01 s and 0.01 s of averaging (about 270 steps); 4 members per batch
    model = SphModel(dp=0.004, spinup=0.01, average=0.01, bucket=4)
    twin = synthesise(model, 0.009, data.reconstruction("S004H40"))
    r = fit.sweep(model, [twin], n=4)[0]
    assert r.ok
    assert r.rd == pytest.approx(0.009, rel=0.1)  # measured: 3.7 % (the 2D loss is rough)
    assert r.metrics["mae_u"] < 0.01  # m/s; 0.004 measured, 0.05 at the grid's first point


@pytest.mark.slow
@pytest.mark.parametrize("datum", ["crest", "bed"])
def test_sph_twin_is_recovered_by_gradient_descent_through_the_particle_solver(datum):
    """Guards gradient descent through the particle solver (the 2D rollout's total derivative,
    calibration/sph.py) in each datum: a twin made by the 2D model at R_d = 9 mm is recovered
    from 20 mm with no fallback to the sweep. About 9 minutes each on the busy 2-core CPU, most
    of it compiling: in the crest datum each new row count of H + R_d is a new program; the
    check of the same gradient against central differences, in both datums, takes 85 to 145
    s."""
    model = SphModel(dp=0.004, spinup=0.01, average=0.01, bucket=4)
    twin = synthesise(model, 0.009, data.reconstruction("S004H40", datum=Datum(datum)))
    r = fit.descend(model, [twin], rd0=START_RD, steps=14, learning_rate=0.4)[0]
    print(datum, r.rd, r.history["sign_agreement"], r.note)
    assert r.method == "gradient", r.note  # no fallback: the 2D gradient was judged reliable
    assert r.history["sign_agreement"] >= 0.8  # rollout vs column gradient
    assert r.rd == pytest.approx(0.009, rel=0.05)


class _WrongSignModel:
    """A stand-in 2D model whose 'rollout' gradient has the wrong sign (no solver, numpy only)."""

    name, bucket, sweep_points = "fake-sph", 4, 6
    gradient_reliability = SphModel.gradient_reliability

    def evaluate(self, rd, targets, weights, gradient=False):
        rd = np.asarray(rd, float)
        err = np.abs(rd - 0.008)
        metrics = {k: err for k in losses.METRICS}
        metrics.update(U_model=np.ones_like(rd), U_data=np.ones_like(rd),
                       grad_column=np.sign(rd - 0.008))
        return Evaluation(objective=err, grad=-np.sign(rd - 0.008), metrics=metrics,
                          u_model=np.zeros((len(rd), targets.z.shape[1])),
                          ok=np.ones(len(rd), bool))


def test_descent_with_an_unreliable_gradient_falls_back_to_the_sweep_and_says_so():
    r = fit.descend(_WrongSignModel(), [data.reconstruction("S004H40")], rd0=START_RD, steps=5)[0]
    assert r.method == "sweep" and "fell back to the sweep" in r.note
    assert "opposite sign" in r.note
    assert r.rd == pytest.approx(0.008, abs=2e-4)  # the sweep's answer; grid step 0.004 -> ~1e-4


# --- batches ---


@pytest.mark.parametrize("level", [pytest.param("continuum", marks=pytest.mark.slow),
                                   "lattice"])  # (the batching is the same code for both: 15 s)
def test_twelve_tests_at_once_equal_twelve_separate_calibrations(level):
    """Guards the vmapped batch of all twelve calibrations against twelve separate ones (the
    continuum variant is slow, about 15 s: its batching is the lattice variant's)."""
    model = MODELS[level]
    profs = data.reconstructions()
    together = fit.sweep(model, profs)  # one vmapped batch of 12 x 12 per stage
    apart = [fit.sweep(model, [p])[0] for p in profs]
    np.testing.assert_allclose([r.rd for r in together], [r.rd for r in apart], rtol=1e-9)
    np.testing.assert_allclose([r.metrics["mae_u"] for r in together],
                               [r.metrics["mae_u"] for r in apart], rtol=1e-9)
    together = fit.descend(model, profs, rd0=START_RD, steps=10)  # equality needs no convergence
    apart = [fit.descend(model, [p], rd0=START_RD, steps=10)[0] for p in profs]
    np.testing.assert_allclose([r.rd for r in together], [r.rd for r in apart], rtol=1e-9)


# --- the study's analysis ---


def test_power_law_fits_recover_known_coefficients():
    a, b = 0.0019, -1.46
    results = []
    for p in data.reconstructions():
        rd = a * p.depth ** (b + 1)  # R_d/H = a H^b exactly
        results.append(fit.Calibration(profile=p, rd=rd, model="synthetic", method="sweep",
                                       loss="mae", metrics={}, u_model=p.u, seconds=0.0))
    study = analysis.fit_study(results)
    assert study["depth_law"]["a"] == pytest.approx(a, rel=1e-10)
    assert study["depth_law"]["b"] == pytest.approx(b, abs=1e-10)
    assert study["depth_law"]["n"] == 6  # the role-C tests only
    assert len(study["validation"]) == 6
    assert max(abs(v["relative_error"]) for v in study["validation"]) < 1e-10
    # R_d/(S0 H) = c u*^d for all tests, from noisy samples (2 % scatter, fixed seed)
    rng = np.random.default_rng(0)
    u = np.linspace(0.03, 0.06, 12)
    law = analysis.fit_power_law(u, 40.0 * u**1.5 * np.exp(0.02 * rng.standard_normal(12)))
    assert law.a == pytest.approx(40.0, rel=0.15) and law.b == pytest.approx(1.5, abs=0.05)
    with pytest.raises(ValueError, match="at least two points"):
        analysis.fit_power_law([0.05], [0.1])


# --- command line ---


def test_calibrate_command_writes_the_table_csv_json_and_figures(tmp_path, capsys, monkeypatch):
    # --method gradient: two tests pad to the 12-member program the tests above compiled (a
    # sweep of two tests is a batch of 24, one more compilation); the sweep is tested above.
    # The resolution ladder runs at 4 and 2 mm only here (1 and 3 mm are two more compilations
    # of the same code; calibration/resolution.py is tested on its own below)
    from calibration import resolution

    monkeypatch.setattr(resolution, "LADDER", (0.004, 0.002))
    out = tmp_path / "cal"
    rc = main(["calibrate", "--tests", "S004H40,S002H80", "--method", "gradient", "--out",
               str(out)])
    assert rc == 0
    with open(out / "calibration.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[:len(COLUMNS)] == list(COLUMNS)
    assert [r["test_id"] for r in rows] == ["S004H40", "S002H80"]
    for r in rows:
        assert 0 < float(r["R_d"]) <= 0.024 and r["model"] == "lattice"
        assert r["method"] == "gradient"
        assert r["reference"] == "log-law reconstruction from U"
        # what was fitted, in which datum: the default loss fits the measured U
        assert r["datum"] == "crest" and r["loss"] == "bulk"
        assert float(r["model_depth"]) == pytest.approx(float(r["depth"]) + float(r["R_d"]))
        assert "bulk velocity" in r["fitted"] and "assumed" in r["mae_against"]
        assert float(r["U_model"]) == pytest.approx(float(r["U_data"]), rel=2e-3)
    study = json.loads((out / "fit.json").read_text())
    assert {"depth_law", "validation", "slope_laws", "shear_law", "settings"} <= set(study)
    assert study["depth_law"]["n"] == 2  # both tests are role C
    assert study["settings"]["datum"] == "crest" and "crests" in study["settings"]["datum_meaning"]
    table = json.loads((out / "calibrated.json").read_text())
    assert table["datum"] == "crest" and set(table["R_d"]) == {"S004H40", "S002H80"}
    printed = capsys.readouterr().out
    assert "RECONSTRUCTION" in printed and "S002H80" in printed
    for name in ("calibrated_profiles.png", "sweep_curves.png", "rd_over_h_vs_depth.png",
                 "rd_vs_dp.png"):
        assert (out / name).stat().st_size > 10_000
    # the intervals: each in its own columns, the resolution interval holding the answer and
    # the extrapolated limit, the other datum's R_d calibrated with the same column
    for r in rows:
        rd, lo, hi = float(r["R_d"]), float(r["R_d_res_lo"]), float(r["R_d_res_hi"])
        r0, err = float(r["R_d_dp0"]), float(r["R_d_dp0_err"])
        assert lo <= rd <= hi and lo <= r0 - err and r0 + err <= hi
        assert float(r["R_d_lattice_dp"]) == rd and float(r["dp"]) == 0.002
        assert r["other_datum"] == "bed" and "same model" in r["R_d_other_datum_is"]
        assert float(r["R_d_other_datum"]) < rd  # the crest reading's deeper flow needs more R_d
    with open(out / "resolution.csv") as f:
        ladder = list(csv.DictReader(f))
    assert [r["test_id"] for r in ladder] == ["S004H40", "S002H80"]
    assert {"R_d_lattice_4mm", "R_d_lattice_2mm", "R_d_continuum", "R_d_dp0"} <= set(ladder[0])
    assert "resolution" in printed and "bed datum" in printed


@pytest.mark.parametrize("argv, message", [
    (["--profile", "{bad}", "--depth", "0.04", "--slope", "0.004"], "above the water surface"),
    (["--profile", "{bad}", "--depth", "0.04"], "--profile needs the flow's --depth"),
    (["--tests", "S004H41"], "unknown test id 'S004H41'"),
    (["--depth", "0.04", "--slope", "0.004"], "describe a --profile FILE"),
    (["--tests", "S004H40", "--dp", "0.005"], "at least 10 are needed"),
    (["--tests", "S004H40", "--datum-offset", "0.03"], "beyond the sphere"),
    (["--tests", "S004H40", "--datum", "bed", "--datum-offset", "0.005"],
     "a distance below the sphere crests"),
    (["--profile", "{low}", "--depth", "0.04", "--slope", "0.004"], "is not above the datum"),
])
def test_calibrate_bad_input_exits_2_with_a_message_and_no_traceback(tmp_path, capsys, argv,
                                                                       message):
    bad = _write(tmp_path / "bad.csv", "z,u\n0.01,0.2\n0.02,0.25\n0.05,0.3\n")
    low = _write(tmp_path / "low.csv", "z,u\n-0.002,0.1\n0.02,0.25\n0.03,0.3\n")
    argv = [a.replace("{bad}", str(bad)).replace("{low}", str(low)) for a in argv]
    assert main(["calibrate", *argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_a_profile_referred_to_a_plane_below_the_crests_calibrates_through_the_cli(tmp_path):
    # a twin: the lattice column's own profile at R_d = 8.7 mm for a flow whose depth and z are
    # measured from 6 mm below the crests (a displacement height), written as a user's file;
    # --datum crest --datum-offset 0.006 must give R_d back, and every output says which datum
    # (H = 0.09 m keeps the model within the 0.125 m of rows the tests above compiled)
    datum = Datum("crest", 0.006)
    like = data.synthetic_profile(np.linspace(0.004, 0.085, 12), np.ones(12), depth=0.09,
                                  slope=0.003, datum=datum)
    twin = synthesise(MODELS["lattice"], TRUE_RD, like)
    path = data.write_profile_csv(twin, tmp_path / "piv.csv")
    assert "6 mm below the sphere crests" in open(path).read()
    out = tmp_path / "cal"
    assert main(["calibrate", "--profile", str(path), "--depth", "0.09", "--slope", "0.003",
                 "--datum", "crest", "--datum-offset", "0.006", "--no-resolution", "--out",
                 str(out)]) == 0
    with open(out / "calibration.csv") as f:
        row = next(csv.DictReader(f))
    assert float(row["R_d"]) == pytest.approx(TRUE_RD, rel=2e-3)
    assert row["datum"] == "crest" and float(row["datum_offset"]) == 0.006
    assert row["loss"] == "mae" and "measured profile" in row["mae_against"]  # measured: MAE
    assert float(row["model_depth"]) == pytest.approx(0.09 + float(row["R_d"]) - 0.006)
    settings = json.loads((out / "fit.json").read_text())["settings"]
    assert "6 mm below the sphere crests" in settings["datum_meaning"]


def test_the_ladders_rungs_share_one_compiled_column_program():
    """The lattice columns of the ladder differ only in d_p, which is traced: their compiled
    parts (`split_static`) are equal, so jit serves every rung with one program, and the padded
    rows hold the deepest test at the finest d_p in either datum."""
    from calibration import resolution
    from jaxsph.columns.common import split_static

    profiles = data.reconstructions()
    cfgs = resolution.rung_configs(profiles, resolution.LADDER)
    statics = {split_static(c, np.float32)[0] for c in cfgs.values()}
    assert len(cfgs) == len(resolution.LADDER) and len(statics) == 1
    deepest = max(column_depth(profiles), column_depth(resolution.other_datum(profiles)))
    assert all(c.rows >= deepest / min(resolution.LADDER) - 0.5 for c in cfgs.values())


def test_the_limit_dp_to_zero_is_the_lines_intercept_and_its_error_includes_the_continuum():
    from calibration.resolution import Resolution, extrapolate

    dps = np.array([0.004, 0.003, 0.002, 0.001])
    exact = 0.010 - 0.5 * dps  # R_d falling linearly with d_p: the intercept, no scatter
    r0, err, slope = extrapolate(dps, exact, continuum=0.0103)
    assert r0 == pytest.approx(0.010, abs=1e-12) and slope == pytest.approx(-0.5)
    assert err == pytest.approx(0.0003, rel=1e-6)  # only the distance to the continuum's R_d
    noisy = exact + np.array([1, -1, -1, 1]) * 1e-4  # a curvature the line cannot follow
    r0n, errn, _ = extrapolate(dps, noisy, continuum=0.010)
    assert errn > abs(r0n - 0.010) > 0  # the intercept's standard error adds to it
    two = extrapolate(dps[:2], exact[:2], continuum=0.010)  # two points: the line is exact
    assert two[0] == pytest.approx(0.010) and two[1] == pytest.approx(0.0, abs=1e-12)
    res = Resolution(test_ids=["T"], dps=dps, lattice=exact[None], continuum=np.array([0.0103]),
                     limit=np.array([r0]), limit_err=np.array([err]),
                     slope=np.array([slope]), seconds=0.0)
    assert res.at(0, 0.003) == exact[1]
    # an answer at 4 mm from a model whose R_d is 5 % above its lattice column's: the limit and
    # its error carry over by that ratio, and the interval holds the answer and the limit
    rd = 1.05 * exact[0]
    assert res.carried(0, rd, 0.004) == pytest.approx((1.05 * r0, 1.05 * err))
    lo, hi = res.interval(0, rd, 0.004)
    assert lo == pytest.approx(rd) and hi == pytest.approx(1.05 * (r0 + err))
    assert res.rows()[0]["R_d_lattice_1mm"] == exact[3]
