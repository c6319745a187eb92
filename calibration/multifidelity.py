"""Calibrating R_d with the 2D particle solver: a multi-fidelity search, a gradient method on
the 2D flow's own derivative, and a plain 2D sweep, all through one path (`calibrate`).

    results = calibrate(profiles, EnsembleSettings(dp=0.004), workdir="out")  # a few 2D stages
    results = calibrate(profiles, EnsembleSettings(dp=0.004), method="gradient")
    results = sweep2d(profiles, EnsembleSettings(dp=0.004), factors=(0.6, 0.8, 1, 1.25, 1.5))

**One path.** Every method shares `calibrate`: the targets (the profiles with their datum and
loss), the start (the column's own calibration), the stages of 2D runs (one ensemble a stage
over every test still open, with tangents where the method needs them), the evaluation of each
run against its target (the same metrics for every method), the stopping rule, the history and
the record. A method only says which runs a test needs first and what its runs make of the next
R (`CorrectedColumn`, `Newton`, `Sweep`: each a `start` and a `step`).

**The search (Choice).** The cheap model is the consistent scheme's own 1D reduction, the
mirrored SPH lattice column at the same d_p (`ColumnConfig(model="lattice",
scheme="consistent")`): its steady profile u_c(R, z), and its exact dependence on R_d, cost
milliseconds. The 2D solver is its expensive correction:

1. R_0 = the column's own calibration (`fit.sweep` of the column against the reference);
2. stage k runs the 2D ensemble at R_k (`ensemble.run_ensemble`) and measures the additive
   correction d_k(z) = u_2D(R_k, z) - u_c(R_k, z) at the reference elevations (and the same for
   the bulk velocity). With two or more stages the correction is interpolated linearly in R
   between them (a secant), else held constant;
3. R_(k+1) = the minimum over R of the loss of the corrected model u_c(R, z) + d(R, z), found on
   a dense grid of column evaluations (one vmapped call) and refined by a parabola;
4. a test stops at stage k when |R_(k+1) - R_k| is within `rd_tol` R_k, or when R_k lies inside
   the ensemble's interval (the members cannot tell R_k from the minimum); its answer is
   R_(k+1), the corrected model's minimum next to the last 2D run (`R_d_run`, within rd_tol of
   it, whose profile and metrics are the ones reported). Only the tests that have not stopped
   run the next stage, for at most `max_stages`.

**The interval.** Each member m gives its own correction d_(k,m) and its own minimiser R*_m of
the corrected model; (R_d_lo, R_d_hi) = (min, max) over the good members, each taken at its
run's estimated asymptote and at that estimate +- its error (`ensemble.asymptote`: a short run
that had not settled widens the interval by as much). It measures how much the answer depends
on the particle arrangement and the run's length, not the uncertainty of the reference data.

**The gradient method** (`method="gradient"`, `jaxsph calibrate --model sph --method gradient`)
is the same loop with step 3 replaced: each stage's runs carry their forward-mode derivative
(`jaxsph.tangents`, the particles' paths held: `GRADIENT_TANGENT`), and R_(k+1) is the Newton
step in ln R_d on the 2D flow itself (`newton_minima`); the Jacobian also gives the data's
interval (`data_interval`). Measured on the twelve tests at 4 mm: one stage each, within 0.27 %
of the search's R_d (docs/results.md, "Exact derivatives of the 2D steady flow").

**The sweep** (`method="sweep"`) runs the 2D ensemble at fixed multiples of the column's R_0
(one stage of tests x R values) and takes the vertex of the parabola through the best point and
its neighbours; it is the plain method the search is compared with (`benchmarks/calibrate_2d.py`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax.numpy as jnp
import numpy as np

from calibration import fit, losses
from calibration.ensemble import DEFAULT_SETTINGS, EnsembleSettings, run_ensemble
from calibration.models import (
    ColumnModel,
    comparable_bulk,
    make_targets,
    max_model_depth,
    rd_upper,
    scored,
)
from jaxsph import distributed
from jaxsph.columns import ColumnConfig
from jaxsph.runner import ChannelSpec, column_depth_bucket

GRID = 97  # R values of the dense column grid of step 3
METHODS = ("multifidelity", "gradient", "sweep")
# The gradient method's tangents (`jaxsph.tangents`): the particles' displacements pass no
# derivative. Measured (benchmarks/tangent_convergence.py, docs/results.md "Exact derivatives"):
# the exact tangent grows exponentially through the particles' paths (S003H80 from -20 to
# 1e22 1/s in 20 s, S002H60 to 1e11 in 30 s: the arrangement is chaotic), while with the paths
# held it is stable and within 0.3 to 2.5 % of the central difference of two runs at R_d
# (1 +- 1 %); relaxed over 0.25 s ("relaxed") it is closer (five of six within 1 %) but would
# diverge where a test's paths separate faster than that: a Newton step needs the held paths'
# safety more than the last per cent of its slope.
GRADIENT_TANGENT = {"positions": "frozen", "time_step": "frozen"}
# the stated noise of a reference whose own error is unknown (a reconstruction's measured U, or
# its assumed profile's points), as a fraction of its U, for the data's interval on R_d
DATA_NOISE = 0.01


def low_fidelity(settings: EnsembleSettings, profiles) -> ColumnModel:
    """The 2D scheme's 1D reduction at the settings' d_p (the cheap model of the search)."""
    depth_max = column_depth_bucket(max_model_depth(profiles))
    cfg = ColumnConfig(model="lattice", dp=settings.dp, turbulence=settings.turbulence,
                       max_depth=depth_max,
                       scheme="consistent" if settings.scheme == "consistent" else "k17",
                       **settings.near_bed())
    return ColumnModel(cfg=cfg, bucket=GRID, sweep_points=12)


def _specs(profiles, rd):
    return [ChannelSpec(depth=p.depth, slope=p.slope, rd=float(r), test_id=p.test_id,
                        bulk_velocity=p.bulk_velocity, datum=p.datum.reference,
                        datum_offset=p.datum.offset) for p, r in zip(profiles, rd, strict=True)]


@dataclasses.dataclass
class Corrected:
    """The corrected cheap model of one test: u_c(R, z) + d(R, z) (step 2 of the search)."""

    rd: list  # R_k of the 2D stages [m]
    du: list  # [M] corrections d_k(z) at the reference elevations [m/s]
    dbulk: list  # corrections of the bulk velocity [m/s]

    def at(self, r):
        """(d(r, z) [len(r), M], d_bulk(r) [len(r)]) by linear interpolation in R (constant
        beyond the stages' range: a secant is not extrapolated)."""
        r = np.atleast_1d(np.asarray(r, float))
        order = np.argsort(self.rd)
        x = np.asarray(self.rd, float)[order]
        du = np.asarray(self.du, float)[order]
        db = np.asarray(self.dbulk, float)[order]
        if len(x) == 1:
            return np.repeat(du, len(r), 0), np.repeat(db, len(r))
        out = np.stack([np.interp(r, x, du[:, j]) for j in range(du.shape[1])], -1)
        return out, np.interp(r, x, db)


def _grid(r_center, r_max):
    """GRID values of R over [r_center / 2, 2 r_center] (log-spaced), clipped to (0, r_max]."""
    g = r_center * np.exp(np.linspace(np.log(0.5), np.log(2.0), GRID))
    return np.minimum(g, r_max)


def corrected_minima(column, profile, corrections, loss: str, r_center: float) -> list:
    """The minimiser R* of the corrected model's loss for one test and each of `corrections`
    (`Corrected`), from one dense column grid around r_center (a single vmapped evaluation,
    shared by all corrections) and a parabola through the best three grid points."""
    weights = losses.loss_weights(loss)
    grid = _grid(r_center, rd_upper(profile))
    t = make_targets([profile], repeats=len(grid))
    ev = column.evaluate(grid, t, weights)
    n = len(profile.z)
    out = []
    for corr in corrections:
        du, db = corr.at(grid)
        u = ev.u_model.copy()
        u[:, :n] += du
        _, objective = scored(t, jnp.asarray(u), jnp.asarray(ev.metrics["U_model"] + db),
                              jnp.asarray(weights))
        obj = np.where(ev.ok, np.asarray(objective, float), np.inf)
        out.append(fit.refined_minimum(grid, obj, v_shaped=loss == "bulk")[0])
    return out


def newton_minima(stage, j, profile, loss: str, r: float) -> tuple[float, list, dict]:
    """The gradient method's step (module docstring): from one 2D stage with tangents, the next
    R of test j by Newton on the bulk loss's root U(R) = U_data, or Gauss-Newton on the
    profile's least squares (loss "mae": the squared misfit of the same points, whose minimum
    is near the MAE's where the misfit is small), from the members' mean and from each good
    member (at its asymptote and +- its error, as the search's interval). Returns (R_next,
    [R_next of each member variant], the Jacobian's record: dU/dR_d, du/dR_d at the points and
    the data's interval).

    The step is taken in ln R_d: R_next = R exp(-r / (R dU/dR_d)) (Newton on U(ln R)). Why: a
    rough-bed flow's velocities go as ln(z / k_s), so U is nearly linear in ln R_d and a step in
    ln R is nearly exact where a step in R overshoots (on the 5 %-biased stand-in of
    tests/test_calibration_2d.py: three stages in R, two in ln R)."""
    z = np.asarray(profile.z, float)
    t1 = make_targets([profile])
    members = stage.member_u_at(j, z)
    dmembers = stage.member_du_at(j, z)
    bulk = np.asarray(comparable_bulk(t1, jnp.asarray(stage.bulk[j]), jnp.asarray(members)))
    dbulk = np.asarray(comparable_bulk(t1, jnp.asarray(stage.dbulk[j]), jnp.asarray(dmembers)))
    u_ref, b_ref = np.asarray(profile.u, float), float(np.asarray(t1.bulk)[0])

    def step(u, du, b, db):
        """The next R: Newton (or Gauss-Newton) in ln R, the derivatives d/d(ln R) = R d/dR,
        the factor held within [1/4, 4] and R within the sphere."""
        if loss == "bulk":
            dlog = -(b - b_ref) / (r * db)
        else:
            res, j_log = u - u_ref, r * du
            dlog = -float(np.sum(j_log * res) / np.sum(j_log * j_log))
        return float(min(r * np.exp(np.clip(dlog, -np.log(4.0), np.log(4.0))),
                         rd_upper(profile)))

    good = stage.ok[j]
    u, du = members[good].mean(0), dmembers[good].mean(0)
    b, db = float(bulk[good].mean()), float(dbulk[good].mean())
    r_next = step(u, du, b, db)
    err = getattr(stage, "asymptote_err", None)
    err = np.zeros(stage.bulk.shape[1]) if err is None else np.nan_to_num(err[j])
    variants = [step((1 + sg * err[m]) * members[m], dmembers[m],
                     (1 + sg * err[m]) * bulk[m], dbulk[m])
                for m in np.flatnonzero(good)
                for sg in ((0.0, 1.0, -1.0) if err[m] > 0 else (0.0,))]
    jac = {"dU_dRd": db, "du_dRd": du, **data_interval(profile, loss, r_next, u, du, db, b_ref)}
    return r_next, variants, jac


def data_interval(profile, loss: str, r: float, u, du, db: float, b_ref: float) -> dict:
    """The data's interval on R_d from the Jacobian: R_d +- 2 sigma_R with the Gauss-Newton
    variance sigma_R^2 = sigma^2 / (J^T J) (J = dU/dR_d for the bulk loss, du(z_i)/dR_d at the
    reference's points for the profile's). sigma: a measured profile's residual standard
    deviation; for a reconstruction, whose own error is unknown, the stated DATA_NOISE of its U
    (the bulk loss: U's error; the profile loss: each point's)."""
    if loss == "bulk":
        sigma, jj = DATA_NOISE * abs(b_ref), db * db
        what = (f"stated: {100 * DATA_NOISE:g} % of U_data (the measured U's own error is not"
                " known)" if profile.reconstructed else
                f"stated: {100 * DATA_NOISE:g} % of the profile's depth mean")
    else:
        res = np.asarray(u) - np.asarray(profile.u, float)
        jj = float(np.sum(np.asarray(du) ** 2))
        if profile.reconstructed:
            sigma = DATA_NOISE * abs(b_ref)
            what = (f"stated: {100 * DATA_NOISE:g} % of U at each point (a reconstruction's"
                    " error is not known)")
        else:
            sigma = float(np.sqrt(np.sum(res**2) / max(len(res) - 1, 1)))
            what = "the residuals' standard deviation at the 2D run"
    s_r = sigma / np.sqrt(jj) if jj > 0 else np.inf
    return {"R_d_data_lo": r - 2 * s_r, "R_d_data_hi": r + 2 * s_r, "data_sigma": sigma,
            "data_sigma_is": what}


def _stage_metrics(stage, i, profile, weights):
    """The 2D stage's metrics for test i against its reference (member mean): the loss terms,
    U_model (the members' mean U over H above the datum, or for a profile's mean the same
    quadrature of the members' mean profile) and its spread."""
    z = np.asarray(profile.z, float)
    u2 = stage.u_at(i, z)
    t = make_targets([profile])
    summ = stage.summary(i)
    bulk = comparable_bulk(t, jnp.asarray([summ["U"]]), jnp.asarray(u2[None]))
    m, objective = scored(t, jnp.asarray(u2[None]), bulk, jnp.asarray(weights))
    m = {k: float(np.asarray(v)[0]) for k, v in m.items()}
    m["objective"] = float(np.asarray(objective)[0])
    return m, u2, summ


@dataclasses.dataclass
class Step:
    """What a 2D method makes of one test's runs at a stage (`calibrate`).

    r_next: the method's next R (its answer if the test stops here) [m].
    lo, hi: the members' interval on it (NaN where the method has none).
    row: which of the test's runs at this stage is the one reported (its profile and metrics).
    final: the method's own reason to stop here (None: the shared stopping rule decides).
    record: further per-stage values for the history and calibration.csv (the gradient
      method's Jacobian and data interval).
    """

    r_next: float
    lo: float = np.nan
    hi: float = np.nan
    row: int = 0
    final: str | None = None
    record: dict = dataclasses.field(default_factory=dict)


class _Method:
    """What every 2D method shares (`calibrate`): no tangents, one run per test and stage from
    R_0, stages named by their number."""

    tangent, tangent_options = False, None

    def start(self, profiles, rd0, column, loss):
        """The runs each test needs first: [[R, ...] per test]."""
        self.column, self.loss = column, loss
        return [[float(r)] for r in rd0]

    def label(self, k: int) -> str:
        """The name of stage k (0-based): its log label and its checkpoint folder."""
        return f"stage {k + 1}"


class CorrectedColumn(_Method):
    """The multi-fidelity step (module docstring): one 2D run per test and stage, the next R the
    minimum of the column corrected by the 2D runs so far."""

    name = "multifidelity"
    lead = "multi-fidelity search, {k} 2D stage(s): R_d is the corrected column's minimum"
    what = "the corrected column's minimum"

    def start(self, profiles, rd0, column, loss):
        self.corr = [Corrected([], [], []) for _ in profiles]
        return super().start(profiles, rd0, column, loss)

    def step(self, i, p, stage, rows, points, rd):
        (m, u2, _), r = points[0], rd[0]
        r_next, r_members = _corrected_step(self.column, self.corr[i], stage, rows[0], p,
                                            self.loss, r, losses.loss_weights(self.loss), m, u2)
        return Step(r_next, float(min(r_members)), float(max(r_members)))


class Newton(_Method):
    """The gradient method's step (module docstring): one 2D run with tangents per test and
    stage, the next R the Newton step on the 2D flow itself (`newton_minima`)."""

    name, tangent = "gradient", True
    lead = ("gradient method, {k} 2D stage(s) with forward-mode tangents: R_d is the Newton"
            " step from the last 2D run")
    what = "the 2D runs' Newton step"

    def __init__(self, tangent_options: dict | None = None):
        self.tangent_options = GRADIENT_TANGENT if tangent_options is None else tangent_options

    def step(self, i, p, stage, rows, points, rd):
        r_next, r_members, jac = newton_minima(stage, rows[0], p, self.loss, rd[0])
        return Step(r_next, float(min(r_members)), float(max(r_members)), record=jac)


class Sweep(_Method):
    """The plain 2D sweep: one stage of runs at fixed multiples of the column's R_0 per test,
    the answer the parabola vertex (the V's apex for the bulk loss) through the best run and its
    neighbours, or the best run; the run reported is the best one. No members' interval."""

    name = "sweep"
    lead = "plain 2D sweep over {n} values of R_d"
    what = "the sweep's minimum"

    def __init__(self, factors=(0.6, 0.8, 1.0, 1.25, 1.5)):
        self.factors = np.sort(np.asarray(factors, float))

    def start(self, profiles, rd0, column, loss):
        super().start(profiles, rd0, column, loss)
        return [list(np.minimum(r * self.factors, rd_upper(p)))
                for p, r in zip(profiles, rd0, strict=True)]

    def label(self, k: int) -> str:
        return "sweep"

    def step(self, i, p, stage, rows, points, rd):
        obj = np.array([pt[0]["objective"] if pt[2]["members_ok"] else np.nan for pt in points])
        b = int(np.nanargmin(obj))
        r_best, vertex = fit.refined_minimum(rd, obj, v_shaped=self.loss == "bulk")
        return Step(float(r_best), row=b,
                    final=("the parabola vertex through the best run and its neighbours (not"
                           " itself run)" if vertex else "the best run of the sweep"))


def _method(method, tangent_options=None, factors=None):
    if not isinstance(method, str):
        return method
    if method not in METHODS:
        raise ValueError(f"unknown 2D method {method!r}; expected one of {', '.join(METHODS)}")
    if method == "gradient":
        return Newton(tangent_options)
    if method == "sweep":
        return Sweep() if factors is None else Sweep(factors)
    return CorrectedColumn()


def calibrate(profiles, settings: EnsembleSettings = DEFAULT_SETTINGS, *, method="multifidelity",
              loss: str | None = None, max_stages: int = 4, rd_tol: float = 0.02,
              workdir: str | None = None, log=print, rd0=None, tangent_options: dict | None = None,
              factors=None):
    """Calibrates every profile with the 2D solver: the one path of every 2D method.

    The targets are the profiles (with their datum and loss); each stage builds the 2D runs that
    the tests still need (one per test, or a sweep's several), runs them as one ensemble
    (`run_ensemble`, with forward-mode tangents where the method needs them), evaluates every
    run against its target (`_stage_metrics`: the same metrics for every method), hands each
    test's runs to its method for the next R (`Step`), and stops a test when the method says so
    or when the next R moves by at most rd_tol R or lies inside the members' interval. The
    record (`fit.Calibration`, its history, OUT/search.json) is the same for every method.

    Returns a list of `fit.Calibration` (method: "multifidelity", "gradient" or "sweep") whose
    `extra` holds R_d_lo, R_d_hi, R_d_run, U_spread, members, sim_time, member_steps and stages
    (and, for the gradient method, dU_dRd and the data's interval), and whose history holds
    every run's R, metrics and stage, and every stage's predicted next R and interval.

    Args:
      profiles: `calibration.data.Profile` list (their sphere diameters must agree).
      settings: the 2D runs (EnsembleSettings).
      method: "multifidelity" (the next R from the corrected column), "gradient" (from the 2D
        runs' own derivative) or "sweep" (one stage at factors x R_0), or an object with the
        methods' interface (a `_Method`: `CorrectedColumn`, `Newton`, `Sweep`).
      loss: "mae" or "bulk" (losses.loss_weights); None: `losses.default_loss`.
      max_stages: 2D stages at most per test.
      rd_tol: a test stops when the next R would move by less than rd_tol R (or lies inside
        the ensemble's interval).
      workdir: folder for the checkpoints and stage records (None: none); a rerun with the same
        folder and inputs resumes (finished stages are read back, not rerun).
      log: progress lines (None: silent).
      rd0: start values [m] per profile (default: the column's own calibration).
      tangent_options: the tangent runs' options (`ensemble.run_ensemble`; method gradient).
      factors: the sweep's multiples of R_0 (method sweep).
    """
    meth = _method(method, tangent_options, factors)
    settings.check()
    say = log or (lambda *a: None)
    ds = {p.sphere_diameter for p in profiles}
    if len(ds) > 1:
        raise ValueError(f"the profiles of one 2D calibration must share the sphere diameter;"
                         f" got {sorted(ds)} m. Calibrate them in separate runs")
    column = low_fidelity(settings, profiles)
    column.check(profiles)
    loss = loss or losses.default_loss(profiles)
    weights = losses.loss_weights(loss)
    t0 = time.perf_counter()
    if rd0 is None:
        rd0 = [c.rd for c in fit.sweep(column, profiles, loss=loss)]
        say("start: the mirrored lattice column's own calibration, R_d = "
            + ", ".join(f"{p.test_id} {1e3 * r:.2f} mm" for p, r in zip(profiles, rd0,
                                                                        strict=True)))
    nt = len(profiles)
    pending = meth.start(profiles, np.asarray(rd0, float), column, loss)
    hist = [{"rd": [], "objective": [], "U_model": [], "U_spread": [], "members_ok": [],
             "stage": [], "predicted": [], "lo": [], "hi": []} for _ in range(nt)]
    record = [{} for _ in range(nt)]
    answer = [None] * nt
    wall_2d, cpu_2d, sim = 0.0, 0.0, np.zeros(nt)
    steps = np.zeros(nt, np.int64)  # member-steps of each test's 2D runs
    for k in range(max_stages):
        todo = [i for i in range(nt) if answer[i] is None]
        if not todo:
            break
        pairs = [(i, r) for i in todo for r in pending[i]]
        label = meth.label(k)
        wd = None if workdir is None else os.path.join(workdir, label.replace(" ", "_"))
        stage = run_ensemble(_specs([profiles[i] for i, _ in pairs], [r for _, r in pairs]),
                             settings, sphere_diameter=profiles[todo[0]].sphere_diameter,
                             workdir=wd, log=log, label=label, tangent=meth.tangent,
                             tangent_options=meth.tangent_options)
        wall_2d += stage.wall
        cpu_2d += stage.cpu
        for i in todo:
            p, h = profiles[i], hist[i]
            rows = [j for j, (ii, _) in enumerate(pairs) if ii == i]
            rd = np.array([pairs[j][1] for j in rows])
            points = [_stage_metrics(stage, j, p, weights) for j in rows]
            sim[i] += settings.duration * settings.members * len(rows)
            if getattr(stage, "steps", None) is not None:
                steps[i] += int(sum(np.sum(stage.steps[j]) for j in rows))
            for r, (m, _, summ) in zip(rd, points, strict=True):
                for key, v in (("rd", float(r)), ("objective", m["objective"]),
                               ("U_model", summ["U"]), ("U_spread", summ["U_spread"]),
                               ("members_ok", summ["members_ok"]), ("stage", k + 1)):
                    h[key].append(v)
                for mm, st in enumerate(summ["status"]):
                    if not st.startswith("ok"):
                        say(f"stage {k + 1}: {p.test_id} at R_d = {1e3 * r:.3f} mm member"
                            f" {mm + 1} excluded: {st}")
            if all(pt[2]["members_ok"] == 0 for pt in points):
                m, u2, summ = points[0]
                answer[i] = (float(rd[0]), m, u2, summ, stage, rows[0],
                             f"every member failed at stage {k + 1}: {summ['status']}",
                             (np.nan, np.nan), float(rd[0]))
                continue
            st = meth.step(i, p, stage, rows, points, rd)
            for key, v in (("predicted", st.r_next), ("lo", st.lo), ("hi", st.hi),
                           *st.record.items()):
                if np.ndim(v) == 0 and not isinstance(v, str):
                    h.setdefault(key, []).append(float(v))
            record[i] = st.record
            r_run = float(rd[st.row])
            m, u2, summ = points[st.row]
            say(f"stage {k + 1}: {p.test_id} R_d = {1e3 * r_run:.3f} mm: 2D U = {summ['U']:.4f}"
                f" +- {summ['U_spread']:.4f} m/s (data {p.bulk_velocity:.4f}), MAE"
                f" {m['mae_u']:.4f} m/s" + (f", dU/dR_d = {st.record['dU_dRd']:.3f} 1/s"
                                            if "dU_dRd" in st.record else "")
                + f"; {meth.what} at {1e3 * st.r_next:.3f} mm"
                + (f" (members {1e3 * st.lo:.3f} .. {1e3 * st.hi:.3f})"
                   if np.isfinite(st.lo) else ""))
            move = abs(st.r_next - r_run)
            inside = st.lo - 1e-12 <= r_run <= st.hi + 1e-12
            if st.final or move <= rd_tol * r_run or inside or k == max_stages - 1:
                why = (st.final if st.final else
                       "the members' own minima bracket the R_d run" if inside else
                       f"it moved by {100 * move / r_run:.2f} % <= {100 * rd_tol:g} %"
                       if move <= rd_tol * r_run else
                       f"stopped after max_stages = {max_stages}, still moving by"
                       f" {100 * move / r_run:.2f} %")
                lead = meth.lead.format(k=k + 1, n=len(rows))
                answer[i] = (st.r_next, m, u2, summ, stage, rows[st.row],
                             f"{lead} (reported: the run at {1e3 * r_run:.3f} mm, its profile"
                             f" and metrics); {why}", (st.lo, st.hi), r_run)
            else:
                pending[i] = [st.r_next]
        if workdir is not None:
            _write_record(workdir, profiles, hist)
    seconds = (time.perf_counter() - t0) / nt
    out = []
    for i, p in enumerate(profiles):
        r, m, u2, summ, stage, j, note, (lo, hi), r_run = answer[i]
        extra = {"R_d_lo": lo, "R_d_hi": hi, "R_d_run": r_run,
                 "U_spread": summ["U_spread"], **_run_extra(summ),
                 "members": summ["members_ok"], "sim_time": float(sim[i]),
                 "member_steps": int(steps[i]), "stages": int(max(hist[i]["stage"])),
                 "cpu_2d": cpu_2d, "wall_2d": wall_2d}
        extra.update({key: record[i][key] for key in ("dU_dRd", "R_d_data_lo", "R_d_data_hi",
                                                      "data_sigma", "data_sigma_is")
                      if key in record[i]})
        out.append(fit.Calibration(profile=p, rd=float(r), model="sph", method=meth.name,
                                   loss=loss, metrics=m, u_model=u2, seconds=seconds,
                                   ok=summ["members_ok"] > 0, note=note,
                                   history={k: np.asarray(v) for k, v in hist[i].items()},
                                   extra=extra, profile_2d=stage.profile(j)))
    return out


def search(profiles, settings: EnsembleSettings = DEFAULT_SETTINGS, *, method="multifidelity",
           **kw):
    """The multi-fidelity search (method "multifidelity") or the gradient method ("gradient"):
    `calibrate` with that method (its arguments)."""
    if method == "sweep":
        raise ValueError("search() runs method multifidelity or gradient; the sweep is sweep2d()")
    return calibrate(profiles, settings, method=method, **kw)


def sweep2d(profiles, settings: EnsembleSettings = DEFAULT_SETTINGS, *,
            factors=(0.6, 0.8, 1.0, 1.25, 1.5), **kw):
    """The plain 2D sweep (`Sweep`): `calibrate` with method "sweep" at R = factors x R_0."""
    return calibrate(profiles, settings, method=Sweep(factors), **kw)


def _corrected_step(column, corr: Corrected, stage, j, p, loss, r, weights, m, u2):
    """The multi-fidelity step of one test (module docstring, steps 2 and 3): the correction
    measured at R_k = r is added to `corr`, and the corrected column's minimum is taken from the
    members' mean and from each good member (and, for a member stopped before its asymptote,
    the member moved by the asymptote's uncertainty either way: the interval includes it).
    Returns (R_next, [R_next of each member variant])."""
    n = len(p.z)
    t1 = make_targets([p])
    evc = column.evaluate(np.array([r]), t1, weights)
    uc, Uc = evc.u_model[0, :n], float(evc.metrics["U_model"][0])
    corr.rd.append(float(r))
    corr.du.append(u2 - uc)
    corr.dbulk.append(m["U_model"] - Uc)
    members = stage.member_u_at(j, p.z)
    member_bulk = np.asarray(comparable_bulk(t1, jnp.asarray(stage.bulk[j]),
                                             jnp.asarray(members)))
    err = getattr(stage, "asymptote_err", None)
    err = np.zeros(stage.bulk.shape[1]) if err is None else np.nan_to_num(err[j])
    per_member = [Corrected(corr.rd[:-1] + [float(r)],
                            corr.du[:-1] + [(1 + sg * err[mm]) * members[mm] - uc],
                            corr.dbulk[:-1] + [(1 + sg * err[mm]) * float(member_bulk[mm]) - Uc])
                  for mm in np.flatnonzero(stage.ok[j])
                  for sg in ((0.0, 1.0, -1.0) if err[mm] > 0 else (0.0,))]
    r_next, *r_members = corrected_minima(column, p, [corr, *per_member], loss, r)
    return r_next, r_members


def _run_extra(summ) -> dict:
    """calibration.csv's columns of how the reported 2D run was made: its c_0 [m/s], the
    asymptote's relative correction of U and that correction's uncertainty."""
    return {k: summ.get(k, np.nan) for k in ("sound_speed", "asymptote", "asymptote_err")}


def _write_record(workdir, profiles, hist):
    if not distributed.is_main():  # (written once: by process 0 of a multi-process run)
        return
    rec = {p.test_id: {k: [float(x) for x in v] for k, v in h.items()}
           for p, h in zip(profiles, hist, strict=True)}
    with open(os.path.join(workdir, "search.json"), "w") as f:
        json.dump(rec, f, indent=1)
