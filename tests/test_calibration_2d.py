"""The 2D calibration (calibration/ensemble/, calibration/calibrate2d.py and its methods): the
buckets, the corrected model, the multi-fidelity search on a stand-in 2D model with a known
answer, one tiny real ensemble with its checkpoint, and the command line's checks.

One real particle run only (S004H40, d_p = 4 mm, 10 columns, 2 members, 0.2 s: about 20 s on
the CPU); the search's logic is tested on a stand-in whose 2D flow is a known function of R_d.
"""

import itertools

import numpy as np
import pytest

from calibration import calibrate2d, corrected, data, ensemble, losses, methods2d, newton
from calibration.ensemble import EnsembleSettings, best_cuts, padding_waste
from calibration.models import make_targets, member_metrics
from jaxsph.cli import main
from jaxsph.runner import ChannelSpec

SETTINGS = EnsembleSettings(dp=0.004, duration=30.0, window=5.0, members=3)


def _interrupted_after(simulate, chunks: int):
    """`simulate` that raises KeyboardInterrupt after its `chunks`-th chunk (its checkpoint
    written): an interrupted run."""
    def interrupted(*args, callback=None, **kw):
        n = [0]

        def cb(info):
            callback(info)
            n[0] += 1
            if n[0] == chunks:
                raise KeyboardInterrupt

        return simulate(*args, callback=cb, **kw)

    return interrupted


def _padded(sizes, groups):
    return sum(max(sizes[i] for i in g) * len(g) for g in groups)


def test_best_cuts_pad_no_more_than_any_other_cut_of_the_sorted_sizes():
    rng = np.random.default_rng(3)
    for _ in range(20):
        sizes = list(rng.integers(100, 1500, rng.integers(1, 9)))
        for count in (1, 2, 3, 4):
            groups = best_cuts(sizes, count)
            assert sorted(i for g in groups for i in g) == list(range(len(sizes)))
            assert len(groups) <= count
            s = sorted(sizes)
            brute = min(
                sum(max(s[a:b]) * (b - a) for a, b in itertools.pairwise((0, *cuts, len(s))))
                for k in range(min(count, len(s)))
                for cuts in itertools.combinations(range(1, len(s)), k))
            assert _padded(sizes, groups) == brute


def test_the_asymptote_of_an_exponential_relaxation_is_found_within_its_stated_error():
    rng = np.random.default_rng(3)
    t = np.arange(1, 17) * 0.5  # an 8 s run's host checks
    for tau, amp in ((7.0, 2e-3), (3.0, -1e-3), (20.0, 5e-4)):
        u = 0.3 * (1 + amp * np.exp(-t / tau)) + 2e-7 * rng.standard_normal(t.size)
        corr, err, fitted = ensemble.asymptote(t, u, window=4.0)
        window_mean = u[t > 4.0].mean()
        truth = 0.3 / window_mean - 1
        assert abs(corr - truth) <= max(err, 1e-6), (tau, corr, truth, err)
        assert err < 0.5 * abs(truth)  # a usable correction, not a shrug
        assert fitted == pytest.approx(tau, rel=0.3)
    # a flow that is already steady needs no correction
    corr, err, _ = ensemble.asymptote(t, np.full(t.size, 0.3), window=4.0)
    assert abs(corr) < 1e-12
    # too few points after the start's transient: no estimate, and it says so
    corr, err, tau = ensemble.asymptote(np.array([0.5, 1.0, 1.5]), np.ones(3), window=1.0)
    assert corr == 0.0 and np.isnan(err) and np.isnan(tau)


def test_the_sound_speed_rule_and_each_bucket_takes_its_fastest_channels():
    assert ensemble.sound_speed_of(0.3) == ensemble.SOUND_SPEED_FLOOR
    assert ensemble.sound_speed_of(1.5) == pytest.approx(15.0)
    specs = [ChannelSpec(depth=0.04, slope=0.004, rd=0.011), ChannelSpec(depth=0.1, slope=0.004,
                                                                         rd=0.007)]
    rule = EnsembleSettings(dp=0.004, sound_speed=None)
    # the shallow slow channel is at the floor; the deep one (u_max about 0.72 m/s) sets 10 u_max
    # for any bucket it is in
    assert ensemble.bucket_sound_speed([0], specs, rule) == ensemble.SOUND_SPEED_FLOOR
    assert 6.5 < ensemble.bucket_sound_speed([0, 1], specs, rule) < 8.0
    assert ensemble.bucket_sound_speed([0], specs, EnsembleSettings(sound_speed=16.0)) == 16.0
    with pytest.raises(ValueError, match="must be positive"):
        EnsembleSettings(sound_speed=-1.0).check()
    # the bed-normal gravity keeps the compression of c_0 = 16 m/s; never raised above g
    assert ensemble.normal_gravity_of(8.0, rule) == pytest.approx(0.25)
    assert ensemble.normal_gravity_of(20.0, rule) == 1.0
    assert ensemble.normal_gravity_of(8.0, EnsembleSettings(compression_sound_speed=None)) == 1.0


def test_padding_waste_counts_the_empty_slots():
    assert padding_waste([100, 200], [[0, 1]]) == pytest.approx(0.25)
    assert padding_waste([100, 200], [[0], [1]]) == 0.0


def test_the_corrected_model_holds_one_stage_and_interpolates_two_without_extrapolating():
    c = corrected.Corrected([0.01], [np.array([0.1, 0.2])], [0.3])
    du, db = c.at([0.005, 0.02])
    np.testing.assert_allclose(du, [[0.1, 0.2], [0.1, 0.2]])
    np.testing.assert_allclose(db, [0.3, 0.3])
    c = corrected.Corrected([0.02, 0.01], [np.array([0.0, 1.0]), np.array([1.0, 0.0])],
                                [2.0, 1.0])
    du, db = c.at([0.005, 0.015, 0.03])
    np.testing.assert_allclose(du, [[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]])
    np.testing.assert_allclose(db, [1.0, 1.5, 2.0])


class _StandIn:
    """A stand-in for a stage of 2D runs: each member's flow is the mirrored lattice column's at
    its R_d times SCALE (the 2D solver's known bias), the members offset by +-OFFSET m/s."""

    SCALE, OFFSET = 0.95, 2e-4
    calls = []
    memo = {}

    H = 1e-4  # relative step of the stand-in's derivative (central differences of the column)

    def __init__(self, specs, settings, tangent=False, **kw):
        type(self).calls.append([s.rd for s in specs])
        self.column = corrected.low_fidelity(settings, PROFILES)
        self.specs, self.wall, self.cpu = specs, 1.0, 1.0
        m = settings.members
        self.offsets = self.OFFSET * np.linspace(-1, 1, m)
        self.ok = np.ones((len(specs), m), bool)
        u = [self._u(i, PROFILES[0].z)[1] for i in range(len(specs))]
        self.bulk = np.array(u)[:, None] + self.offsets[None]
        if tangent:  # the stand-in's exact dU/dR_d (its 2D flow is SCALE x the column's)
            d = [self._du(i, PROFILES[0].z)[1] for i in range(len(specs))]
            self.dbulk = np.repeat(np.array(d)[:, None], m, 1)

    def _u(self, i, z, rd=None):
        p = next(p for p in PROFILES if p.test_id == self.specs[i].test_id)
        rd = self.specs[i].rd if rd is None else rd
        key = (p.test_id, rd)
        if key not in self.memo:
            ev = self.column.evaluate(np.array([rd]), make_targets([p]),
                                      losses.loss_weights("mae"))
            self.memo[key] = (ev.u_model[0, : len(p.z)], float(ev.metrics["U_model"][0]))
        u, bulk = self.memo[key]
        return self.SCALE * np.interp(z, p.z, u), self.SCALE * bulk

    def _du(self, i, z):
        r = self.specs[i].rd
        (u1, b1), (u0, b0) = self._u(i, z, r * (1 + self.H)), self._u(i, z, r * (1 - self.H))
        return (u1 - u0) / (2 * self.H * r), (b1 - b0) / (2 * self.H * r)

    def member_du_at(self, i, z):
        return np.repeat(self._du(i, z)[0][None], len(self.offsets), 0)

    def member_u_at(self, i, z):
        return self._u(i, z)[0][None] + self.offsets[:, None]

    def u_at(self, i, z):
        return self.member_u_at(i, z).mean(0)

    def summary(self, i):
        u = self.bulk[i]
        return {"U": float(u.mean()), "U_spread": float(u.std(ddof=1)), "members_ok": len(u),
                "members": len(u), "max_drift": 0.0, "status": ["ok"] * len(u)}

    def profile(self, i):
        return {"z": np.zeros(1), "z_datum": np.zeros(1), "u": np.zeros(1), "dudz": np.zeros(1),
                "tau": np.zeros(1)}


PROFILES = [data.reconstruction("S004H40"), data.reconstruction("S002H60")]


def _stand_in_minimum(p):
    """The stand-in's own minimum for profile p, by brute force on a fine grid (in batches of
    the column's bucket of 97, so that its compiled program serves them)."""
    column = corrected.low_fidelity(SETTINGS, PROFILES)
    w = losses.loss_weights(losses.default_loss(PROFILES))  # (reconstructions: the bulk loss)
    grid = np.geomspace(0.002, 0.024, 4 * corrected.GRID)
    t = make_targets([p], repeats=corrected.GRID)
    obj = []
    for part in grid.reshape(4, -1):
        ev = column.evaluate(part, t, w)
        m = member_metrics(t, _StandIn.SCALE * ev.u_model, _StandIn.SCALE * ev.metrics["U_model"])
        obj.append(np.asarray(losses.objective(m, w)))
    return grid[int(np.argmin(np.concatenate(obj)))]


def test_the_search_finds_the_stand_in_solvers_own_minimum_in_few_stages(monkeypatch):
    monkeypatch.setattr(calibrate2d, "run_ensemble", _StandIn)
    _StandIn.calls = []
    res = calibrate2d.search(PROFILES, SETTINGS, log=None, rd_tol=0.01)
    for r, p in zip(res, PROFILES, strict=True):
        assert r.rd == pytest.approx(_stand_in_minimum(p), rel=0.015)  # grid 0.6 %, rd_tol 1 %
        assert r.extra["stages"] <= 3
        assert r.extra["R_d_lo"] <= r.extra["R_d_hi"]
        assert r.method == "multifidelity" and "2D stage(s)" in r.note
    # later stages run only the tests that have not stopped
    assert len(_StandIn.calls[0]) == 2 and all(len(c) <= 2 for c in _StandIn.calls)


def test_the_sweep_goes_through_the_same_path_in_one_stage(monkeypatch):
    """The plain 2D sweep is `calibrate`'s third method: one ensemble of every test x factor,
    the same history and record as the search (each run's R, objective and stage), the answer
    the V's apex of the bulk loss through the best run and its neighbours. The stand-in's U is
    nearly linear in ln R_d over a 10 % step, so the apex lands within 1 % of its minimum."""
    monkeypatch.setattr(calibrate2d, "run_ensemble", _StandIn)
    _StandIn.calls = []
    factors = (0.7, 0.8, 0.9, 1.0, 1.1)
    res = calibrate2d.sweep2d(PROFILES, SETTINGS, log=None, factors=factors)
    assert len(_StandIn.calls) == 1 and len(_StandIn.calls[0]) == 2 * len(factors)
    for r, p in zip(res, PROFILES, strict=True):
        assert r.method == "sweep" and r.extra["stages"] == 1
        assert list(r.history["stage"]) == [1] * len(factors)
        assert r.rd == pytest.approx(_stand_in_minimum(p), rel=0.01)
        # the reported run is the best of the sweep
        assert r.extra["R_d_run"] == r.history["rd"][int(np.argmin(r.history["objective"]))]
        assert r.history["predicted"][0] == r.rd
    with pytest.raises(ValueError, match="unknown 2D method"):
        calibrate2d.calibrate(PROFILES, SETTINGS, method="secant", log=None)


def test_the_gradient_method_takes_newton_steps_on_the_stand_ins_exact_derivative(monkeypatch):
    """--method gradient through the same loop: Newton (in ln R_d) on the bulk loss's root with
    the stand-in 2D flow's own dU/dR_d reaches the R_d where its U meets the data, and reports
    the data's interval from the Jacobian (U_data's stated 1 % over |dU/dR_d|). The stand-in is
    5 % slower than the column that starts the search (the real 2D flows: within 0.5 %), so it
    takes three stages at rd_tol = 1 %."""
    monkeypatch.setattr(calibrate2d, "run_ensemble", _StandIn)
    _StandIn.calls = []
    res = calibrate2d.search(PROFILES, SETTINGS, log=None, rd_tol=0.01, method="gradient")
    for r, p in zip(res, PROFILES, strict=True):
        assert r.method == "gradient" and "Newton step" in r.note
        assert r.extra["stages"] <= 3
        # the stand-in's U at the answer meets the data (U is ~ -20 / s x R_d: 1e-4 m/s is
        # about 5e-6 m of R_d)
        spec = ChannelSpec(depth=p.depth, slope=p.slope, rd=r.rd, test_id=p.test_id)
        u_at = _StandIn([spec], SETTINGS)._u(0, p.z)[1]
        assert u_at == pytest.approx(p.bulk_velocity, abs=2e-4)
        d = r.extra["dU_dRd"]
        assert d < 0  # a rougher bed is slower
        half = 0.5 * (r.extra["R_d_data_hi"] - r.extra["R_d_data_lo"])
        assert half == pytest.approx(2 * newton.DATA_NOISE * p.bulk_velocity / abs(d),
                                     rel=1e-9)
        assert "not known" in r.extra["data_sigma_is"]
        assert r.extra["R_d_lo"] <= r.extra["R_d_hi"]


@pytest.mark.parametrize("method", methods2d.METHODS)
def test_the_command_line_runs_every_2d_method_through_the_one_path(monkeypatch, tmp_path,
                                                                   method):
    """`jaxsph calibrate --model sph --method M` for each method (the stand-in 2D solver):
    calibration.csv holds every test, its method, its 2D run and its interval columns."""
    import csv

    monkeypatch.setattr(calibrate2d, "run_ensemble", _StandIn)
    out = tmp_path / method
    code = main(["calibrate", "--model", "sph", "--tests", "S004H40,S002H60", "--method", method,
                 "--no-resolution", "--out", str(out), "--quiet"])
    assert code == 0
    with open(out / "calibration.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["test_id"] for r in rows] == ["S004H40", "S002H60"]
    for r in rows:
        assert r["method"] == method and float(r["R_d_run"]) > 0
        assert (float(r["R_d_lo"]) <= float(r["R_d_hi"])) == (method != "sweep")
        assert ("R_d_data_lo" in r and r["R_d_data_lo"] not in ("", "nan")) == (
            method == "gradient")


def test_the_data_interval_of_a_measured_profile_uses_its_residuals():
    p = data.synthetic_profile(np.linspace(0.005, 0.04, 8), np.linspace(0.2, 0.4, 8),
                               depth=0.04, slope=0.004)
    u = np.asarray(p.u) + 0.01 * (-1.0) ** np.arange(8)  # residuals of 0.01 m/s
    du = np.full(8, -10.0)
    d = newton.data_interval(p, "mae", 0.01, u, du, -10.0, 0.3)
    sigma = np.sqrt(8 * 0.01**2 / 7)
    assert d["data_sigma"] == pytest.approx(sigma)
    assert d["R_d_data_hi"] - 0.01 == pytest.approx(2 * sigma / np.sqrt(8 * 100.0))
    assert "residuals" in d["data_sigma_is"]


def test_a_tiny_real_ensemble_checkpoints_reads_back_and_resumes_to_the_same_result(
        tmp_path, monkeypatch):
    s = EnsembleSettings(dp=0.004, duration=0.2, window=0.1, members=2, columns=10,
                         chunk=0.02)
    spec = [ChannelSpec(depth=0.04, slope=0.004, rd=0.006, test_id="S004H40")]
    a = ensemble.run_ensemble(spec, s, workdir=str(tmp_path), log=None)
    assert a.flags.tolist() == [[0, 0]] and a.ok.all()
    # the members differ by their displacement, but only a little (measured 1e-5 relative)
    assert a.bulk[0, 0] != a.bulk[0, 1]
    assert abs(a.bulk[0, 0] / a.bulk[0, 1] - 1) < 1e-3
    # z = 20 mm above the crests is 26 mm above the zero-velocity plane (the crest datum)
    u0 = ensemble.buckets.column_start(spec[0], s, 0.024)(np.array([0.026]))[0]
    assert a.u_at(0, [0.02])[0] == pytest.approx(u0, rel=0.01)  # 0.2 s from the column start
    prof = a.profile(0)
    assert len(prof["z"]) == 12 and np.all(np.diff(prof["z"]) > 0)  # 46 mm of 4 mm rows
    np.testing.assert_allclose(prof["z_datum"], prof["z"] - 0.006)
    # every dataset of the bucket's checkpoint says its units and meaning (jaxsph/outputs.py)
    import h5py

    from jaxsph import outputs

    with h5py.File(tmp_path / "bucket_0.h5") as f:
        found = []
        f.visititems(lambda name, obj: found.append((name, dict(obj.attrs)))
                     if isinstance(obj, h5py.Dataset) else None)
    assert {"checkpoint/accum/wu", "series/u"} <= {name for name, _ in found}
    for name, attrs in found:
        assert attrs.get("units", "?") != "?", name
        assert attrs.get("meaning", outputs.NOT_DESCRIBED) != outputs.NOT_DESCRIBED, name

    def no_run(*args, **kw):
        raise AssertionError("a finished bucket was run again")

    real = ensemble.run.simulate
    monkeypatch.setattr(ensemble.run, "simulate", no_run)
    b = ensemble.run_ensemble(spec, s, workdir=str(tmp_path), log=None)
    np.testing.assert_array_equal(a.bulk, b.bulk)

    # interrupted after a checkpoint (one after every chunk), then resumed: the same result
    s_ck = EnsembleSettings(**{**s.__dict__, "checkpoint_every": 0.0})
    monkeypatch.setattr(ensemble.run, "simulate", _interrupted_after(real, 4))
    with pytest.raises(KeyboardInterrupt):
        ensemble.run_ensemble(spec, s_ck, workdir=str(tmp_path / "cut"), log=None)
    monkeypatch.setattr(ensemble.run, "simulate", real)
    c = ensemble.run_ensemble(spec, s_ck, workdir=str(tmp_path / "cut"), log=None)
    np.testing.assert_array_equal(a.bulk, c.bulk)  # measured: bit-identical
    with pytest.raises(ValueError, match="other inputs"):
        ensemble.run_ensemble(spec, EnsembleSettings(**{**s.__dict__, "seed": 5}),
                              workdir=str(tmp_path), log=None)


@pytest.mark.parametrize("argv, message", [
    (["--members", "0"], "at least one realisation"),
    (["--time", "5", "--window", "6"], "shorter than the run"),
    (["--resume", "/nonexistent/folder"], "no interrupted 2D calibration there"),
    (["--length", "-1"], "positive multiple of the depth"),
    (["--columns", "6"], "at least 3 cutoffs"),
])
def test_the_2d_calibration_refuses_bad_input_with_a_message(tmp_path, capsys, argv, message):
    code = main(["calibrate", "--model", "sph", "--tests", "S004H40", "--out",
                 str(tmp_path / "out"), *argv])
    assert code == 2
    assert message in capsys.readouterr().err


def test_the_2d_calibration_will_not_overwrite_an_earlier_one_without_resume(tmp_path, capsys):
    (tmp_path / "2d" / "stage_1").mkdir(parents=True)
    (tmp_path / "2d" / "stage_1" / "bucket_0.h5").write_bytes(b"")
    code = main(["calibrate", "--model", "sph", "--tests", "S004H40", "--out", str(tmp_path)])
    assert code == 2
    assert f"--resume {tmp_path}" in capsys.readouterr().err


def test_multifidelity_needs_the_2d_model(capsys):
    assert main(["calibrate", "--method", "multifidelity"]) == 2
    assert "use it with --model sph" in capsys.readouterr().err


def test_2d_runs_at_the_calibrated_spacing_take_the_2d_solvers_own_rd():
    import json
    import pathlib

    from jaxsph import cases

    root = pathlib.Path(__file__).parents[1]
    # each datum's 4 mm calibration with the near-bed discretisation of issue 26, which 2D runs
    # of its d_p and scheme take; other spacings and schemes take the column's
    for datum, name, record in (("crest", "calibrated_2d.json", "calibration_2d_4mm_crest"),
                                ("bed", "calibrated_2d_bed.json", "calibration_2d_4mm_bed")):
        shipped = json.loads((root / "jaxsph" / "data" / name).read_text())
        made = json.loads((root / "benchmarks" / "results" / record /
                           "calibrated.json").read_text())
        assert shipped == made  # the shipped table is the recorded calibration's output
        assert shipped["datum"] == datum and shipped["dp"] == 0.004
        rd_2d = made["R_d"]["S004H40"]
        assert cases.calibrated_rd("S004H40", dp=0.004, scheme="consistent",
                                   datum=datum) == rd_2d
        column = cases.calibrated_rd("S004H40", datum=datum)
        assert column != rd_2d
        assert cases.calibrated_rd("S004H40", dp=0.003, scheme="consistent",
                                   datum=datum) == column
        assert cases.calibrated_rd("S004H40", dp=0.004, scheme="k17", datum=datum) == column


def test_profiles_2d_csv_gives_z_above_the_profiles_datum_and_above_the_bed(tmp_path):
    # the crest datum: the zero-velocity plane lies R_d = 6 mm below the crests, so a row 2 mm
    # above that plane is 4 mm inside the roughness zone (z = -4 mm), as in the reference files
    import csv
    from types import SimpleNamespace

    from calibration.outputs import write_profiles_2d

    ref = data.reconstruction("S004H40")
    prof = {"z": np.array([0.002, 0.010]), "z_datum": np.array([-0.004, 0.004]),
            "u": np.array([0.1, 0.2]), "dudz": np.array([5.0, 4.0]), "tau": np.array([1e-3, 2e-3])}
    path = write_profiles_2d([SimpleNamespace(profile=ref, profile_2d=prof)],
                             tmp_path / "profiles_2d.csv")
    with open(path) as f:
        rows = list(csv.DictReader(f))
    assert [float(r["z"]) for r in rows] == [-0.004, 0.004]
    assert [float(r["z_bed"]) for r in rows] == [0.002, 0.010]
    assert [float(r["u"]) for r in rows] == [0.1, 0.2]


@pytest.mark.slow  # (about a minute: one compiled tangent program of the tiny ensemble)
def test_a_tangent_ensemble_resumes_from_its_checkpoint_to_the_same_derivative(
        tmp_path, monkeypatch):
    """The tangent rides in the bucket's checkpoint: a run interrupted after its fourth chunk
    and resumed ends with the same dU/dR_d and accumulator tangents, to the bit."""
    s = EnsembleSettings(dp=0.004, duration=0.2, window=0.1, members=2, columns=10,
                         chunk=0.02, checkpoint_every=0.0)
    spec = [ChannelSpec(depth=0.04, slope=0.004, rd=0.006, test_id="S004H40")]
    opts = newton.GRADIENT_TANGENT
    a = ensemble.run_ensemble(spec, s, workdir=str(tmp_path / "a"), log=None, tangent=True,
                              tangent_options=opts)
    assert np.all(np.isfinite(a.dbulk)) and np.all(a.dbulk < 0)
    real = ensemble.run.simulate
    monkeypatch.setattr(ensemble.run, "simulate", _interrupted_after(real, 4))
    with pytest.raises(KeyboardInterrupt):
        ensemble.run_ensemble(spec, s, workdir=str(tmp_path / "b"), log=None, tangent=True,
                              tangent_options=opts)
    monkeypatch.setattr(ensemble.run, "simulate", real)
    c = ensemble.run_ensemble(spec, s, workdir=str(tmp_path / "b"), log=None, tangent=True,
                              tangent_options=opts)
    np.testing.assert_array_equal(a.bulk, c.bulk)
    np.testing.assert_array_equal(a.dbulk, c.dbulk)
    for k in a.daccum[0]:
        np.testing.assert_array_equal(a.daccum[0][k], c.daccum[0][k])
    np.testing.assert_array_equal(a.dseries[0], c.dseries[0])
    with pytest.raises(ValueError, match="other inputs"):  # a plain run cannot take it up
        ensemble.run_ensemble(spec, s, workdir=str(tmp_path / "b"), log=None)
